"""Tracking node: ``/scan`` + ``/odom`` -> ``/hdagap/tracks``.

Each scan is paired with the odometry of its stamp (:class:`~hdagap_bringup.stack.OdometryBuffer`;
after ``odom_wait_s`` without it, the latest older odometry serves), then
:class:`~hdagap_bringup.stack.TrackingCore` updates the tracks, published with the scan's stamp.
When scans come faster than they are processed only the newest is kept; a scan of a stamp
already handled (the lockstep simulator repeating a step) gets its tracks again, and no update.
Every scan is checked (:mod:`hdagap_msgs_py.scan_check`): each defect found is counted and
warned about at most once per ``WARN_PERIOD_S`` per cause; a scan stamped before the last one
(a bag looping) resets the tracks.
"""

from __future__ import annotations

import time
from typing import Any

from nav_msgs.msg import Odometry
from sensor_msgs.msg import LaserScan, PointCloud2

from hdagap_bringup.graph import default_parameters, tracking_params
from hdagap_bringup.node_runtime import GraphNode, run_node
from hdagap_bringup.stack import TRACKING_CAUSES, OdometryBuffer, TrackingCore
from hdagap_msgs_py import codecs
from hdagap_msgs_py.scan_check import CauseLimiter
from hdagap_msgs_py.topics import ODOM, SCAN, TRACKS
from hdagap_msgs_py.types import LaserScanData

WARN_PERIOD_S = 10.0
"""Shortest wall time between two warnings about the same kind of scan defect."""


class TrackingNode(GraphNode):
    def __init__(self) -> None:
        super().__init__("tracking", default_parameters("tracking"))
        self.core = TrackingCore(*tracking_params(self.params))
        self.odometry = OdometryBuffer()
        self.odom_wait_s = self.number("odom_wait_s")
        self.scan: tuple[int, LaserScanData, float] | None = None
        self.last: tuple[int, PointCloud2] | None = None
        self.dropped_scans = 0
        self.limiter = CauseLimiter(WARN_PERIOD_S)
        self.tracks_pub = self.publisher(PointCloud2, TRACKS)
        self.subscribe(LaserScan, SCAN, self.on_scan)
        self.subscribe(Odometry, ODOM, self.on_odom)

    def on_scan(self, msg: LaserScan) -> None:
        stamp_ns = codecs.ns_of(msg.header.stamp)
        if self.last is not None and stamp_ns == self.last[0]:
            self.tracks_pub.publish(self.last[1])
            return
        if self.scan is not None:
            self.dropped_scans += 1
        self.scan = (stamp_ns, codecs.decode_scan(msg), time.monotonic())

    def on_odom(self, msg: Odometry) -> None:
        self.odometry.add(codecs.decode_odometry(msg))

    def poll(self) -> None:
        if self.scan is None:
            return
        stamp_ns, scan, received = self.scan
        odom = self.odometry.pair(scan.stamp_s)
        if odom is None:
            if time.monotonic() - received < self.odom_wait_s:
                return
            odom = self.odometry.at_or_before(scan.stamp_s) or self.odometry.latest
            if odom is None:
                self.get_logger().warn("no odometry yet: scan dropped", throttle_duration_sec=5.0)
                self.scan = None
                return
        self.scan = None
        tracks = self.core.step(scan, odom)
        for cause in self.core.last_causes:
            if self.limiter.allow(cause, time.monotonic()):
                self.get_logger().warn(
                    f"scan at {scan.stamp_s:.3f} s: {cause}: {TRACKING_CAUSES[cause]} "
                    f"(each one counted; warned at most every {WARN_PERIOD_S:.0f} s)"
                )
        msg = codecs.encode_tracks(tracks, stamp_ns)
        self.tracks_pub.publish(msg)
        self.last = (stamp_ns, msg)

    def statistics(self) -> dict[str, Any]:
        counters = {f"tracker_{k}": v for k, v in self.core.tracker.counters.values.items()}
        counters.update(self.core.counters.values)
        counters["tracking_dropped_scans"] = self.dropped_scans
        return {"timings_s": self.core.timings_s, "counters": counters}


def main() -> int:
    return run_node(TrackingNode)


if __name__ == "__main__":
    raise SystemExit(main())
