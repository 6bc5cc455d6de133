"""Planner node: tracks + safe distances + odometry + goal -> ``/hdagap/plan`` (nav_msgs/Path).

For the newest track table it pairs the odometry of the same stamp and, when the planning
schedule says a plan is due, the safe distances of that stamp, then runs
:class:`~hdagap_bringup.stack.PlanningCore`. A plan is stamped with the time it takes over
(``latency_steps`` after its tracks); the safety node adopts it then. With ``lockstep`` the node
also reports each handled stamp on :data:`~hdagap_bringup.graph.PLANNER_DONE_TOPIC`, after the
plan, so that the lockstep simulator does not run ahead of planning; tracks of a stamp already
handled (the simulator repeating a step) get the same answer again; tracks stamped before the
last (the clock jumped back: a bag looping) restart the planning schedule.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from hdagap_bringup.graph import PLANNER_DONE_TOPIC, default_parameters, goal_of, planner_params
from hdagap_bringup.node_runtime import GraphNode, run_node
from hdagap_bringup.stack import OdometryBuffer, PlanningCore
from hdagap_msgs_py import codecs, markers
from hdagap_msgs_py.topics import (
    FRAME_MAP,
    FRAME_ODOM,
    GOAL_POSE,
    MARKERS,
    ODOM,
    PLAN,
    RELIABLE_QOS,
    SAFE_DISTANCES,
    TRACKS,
)
from hdagap_msgs_py.wire import s_from_ns

SAFE_DISTANCE_BACKLOG = 50
"""Safe-distance tables kept while waiting for their tracks (or for a goal)."""

SAFE_DISTANCE_WARN_S = 2.0
"""A due plan waiting this long (wall) for its safe distances gets a warning."""


class PlannerNode(GraphNode):
    def __init__(self) -> None:
        super().__init__("planner", default_parameters("planner"))
        planner, schedule = planner_params(self.params)
        self.core = PlanningCore(planner, schedule, goal_of(self.params, "planner"))
        self.dt_s = planner.dt_s
        self.odom_wait_s = self.number("odom_wait_s")
        self.odometry = OdometryBuffer()
        self.tracks: tuple[int, np.ndarray, float] | None = None
        self.safe: dict[int, PointCloud2] = {}
        self.last: tuple[int, Path | None] | None = None
        self.dropped_tracks = 0
        self.plan_pub = self.publisher(Path, PLAN)
        self.markers_pub = (
            self.publisher(MarkerArray, MARKERS) if self.params["publish_markers"] else None
        )
        self.board = markers.MarkerBoard()
        self.horizon_s = planner.horizon_steps * planner.dt_s
        self.done_pub = (
            self.publisher(Clock, PLANNER_DONE_TOPIC, RELIABLE_QOS)
            if self.params["lockstep"]
            else None
        )
        self.subscribe(PointCloud2, TRACKS, self.on_tracks)
        self.subscribe(PointCloud2, SAFE_DISTANCES, self.on_safe_distances)
        self.subscribe(Odometry, ODOM, lambda msg: self.odometry.add(codecs.decode_odometry(msg)))
        self.subscribe(PoseStamped, GOAL_POSE, self.on_goal)

    def on_tracks(self, msg: PointCloud2) -> None:
        stamp_ns = codecs.table_stamp_ns(msg)
        if self.last is not None and stamp_ns == self.last[0]:
            self.answer(stamp_ns, self.last[1])
            return
        if self.last is not None and stamp_ns < self.last[0]:
            self.get_logger().warn(
                f"tracks stamped {s_from_ns(self.last[0] - stamp_ns):.3f} s before the last: "
                "the clock jumped back, planning starts afresh"
            )
            self.core.reset()
            self.last = None
            self.safe = {ns: m for ns, m in self.safe.items() if ns <= stamp_ns}
        try:
            tracks = codecs.decode_tracks(msg)
        except ValueError as err:
            self.reject(f"track table rejected: {err}")
            return
        if self.tracks is not None:
            self.dropped_tracks += 1
        self.tracks = (stamp_ns, tracks, time.monotonic())

    def on_safe_distances(self, msg: PointCloud2) -> None:
        self.safe[codecs.table_stamp_ns(msg)] = msg
        if len(self.safe) > SAFE_DISTANCE_BACKLOG:
            del self.safe[min(self.safe)]

    def on_goal(self, msg: PoseStamped) -> None:
        if msg.header.frame_id not in (FRAME_ODOM, FRAME_MAP, ""):
            self.get_logger().warn(f"goal in frame {msg.header.frame_id!r} taken as {FRAME_ODOM!r}")
        self.core.goal_xy_m = np.array(codecs.decode_goal(msg))
        self.get_logger().info(
            f"goal ({self.core.goal_xy_m[0]:.3f}, {self.core.goal_xy_m[1]:.3f}) m"
        )

    def poll(self) -> None:
        if self.tracks is None or self.core.goal_xy_m is None:
            return
        stamp_ns, tracks, received = self.tracks
        stamp_s = s_from_ns(stamp_ns)
        waited_s = time.monotonic() - received
        odom = self.odometry.pair(stamp_s)
        if odom is None:
            if waited_s < self.odom_wait_s:
                return
            odom = self.odometry.at_or_before(stamp_s) or self.odometry.latest
            if odom is None:
                self.tracks = None
                return
        safe = None
        if self.core.due(stamp_s):
            msg = self.safe.get(stamp_ns)
            if msg is None:
                if waited_s > SAFE_DISTANCE_WARN_S:
                    self.get_logger().warn(
                        "a plan is due but no safe distances arrived for its tracks",
                        throttle_duration_sec=5.0,
                    )
                return
            try:
                safe = codecs.decode_safe_distances(msg, self.dt_s)
            except ValueError as err:
                del self.safe[stamp_ns]
                self.reject(f"safe-distance table rejected: {err}")
                return
        self.tracks = None
        self.safe = {ns: m for ns, m in self.safe.items() if ns > stamp_ns}
        result = self.core.step(stamp_s, odom, tracks, safe)
        plan = None if result is None else codecs.encode_plan(result.plan)
        self.last = (stamp_ns, plan)
        self.answer(stamp_ns, plan)
        if result is not None and self.markers_pub is not None:
            view = markers.robot_view(
                result.plan.positions_m[0],
                [(g.start_xy_m, g.end_xy_m) for g in result.gaps],
                result.candidates,
                result.chosen,
                tracks,
                safe,
                self.core.goal_xy_m,
                self.horizon_s,
            )
            self.markers_pub.publish(codecs.encode_markers(*self.board.update(view), stamp_ns))

    def answer(self, stamp_ns: int, plan: Path | None) -> None:
        """The plan started at ``stamp_ns`` (if any), then the lockstep report of the step."""
        if plan is not None:
            self.plan_pub.publish(plan)
        if self.done_pub is not None:
            self.done_pub.publish(codecs.encode_clock(stamp_ns))

    def statistics(self) -> dict[str, Any]:
        t = self.core.timings_s
        counters = dict(self.core.counters.values)
        counters["planner_dropped_tracks"] = self.dropped_tracks
        counters["planner_rejected_tables"] = self.rejected_tables
        return {
            "timings_s": {"dagap": t["dagap"], "cfs": t["cfs"], "plan_total": t["plan"]},
            "counters": counters,
        }


def main() -> int:
    return run_node(PlannerNode)


if __name__ == "__main__":
    raise SystemExit(main())
