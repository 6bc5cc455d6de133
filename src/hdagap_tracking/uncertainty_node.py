"""Uncertainty node: ``/hdagap/tracks`` -> ``/hdagap/safe_distances`` (paper algorithm 2).

For every track table, the robust safe distance of each track at each horizon step and the
replan step ``k``, stamped with the tracks' time. A table that is not a track table is
dropped, counted and warned about (at most every 10 s).
"""

from __future__ import annotations

import time
from typing import Any

from sensor_msgs.msg import PointCloud2

from hdagap_bringup.graph import default_parameters, uncertainty_params
from hdagap_bringup.node_runtime import GraphNode, run_node
from hdagap_msgs_py import codecs
from hdagap_msgs_py.topics import SAFE_DISTANCES, TRACKS
from hdagap_msgs_py.wire import s_from_ns
from hdagap_tracking.uncertainty import robust_safe_distances


class UncertaintyNode(GraphNode):
    def __init__(self) -> None:
        super().__init__("uncertainty", default_parameters("uncertainty"))
        self.analysis = uncertainty_params(self.params)
        self.timings_s: dict[str, list[float]] = {"uncertainty": []}
        self.safe_pub = self.publisher(PointCloud2, SAFE_DISTANCES)
        self.subscribe(PointCloud2, TRACKS, self.on_tracks)

    def on_tracks(self, msg: PointCloud2) -> None:
        stamp_ns = codecs.table_stamp_ns(msg)
        try:
            tracks = codecs.decode_tracks(msg)
        except ValueError as err:
            self.reject(f"track table rejected: {err}")
            return
        c0 = time.perf_counter()
        safe = robust_safe_distances(tracks, self.analysis, s_from_ns(stamp_ns))
        self.timings_s["uncertainty"].append(time.perf_counter() - c0)
        self.safe_pub.publish(codecs.encode_safe_distances(safe, stamp_ns))

    def statistics(self) -> dict[str, Any]:
        return {
            "timings_s": self.timings_s,
            "counters": {"uncertainty_rejected_tracks": self.rejected_tables},
        }


def main() -> int:
    return run_node(UncertaintyNode)


if __name__ == "__main__":
    raise SystemExit(main())
