"""Safety node: plan + tracks + odometry -> ``/cmd_vel``, once per control step.

Every track table is a control step: paired with the odometry of its stamp, it goes through
:class:`~hdagap_bringup.stack.SafetyCore` (adopt the newest plan whose stamp has come, reference
tracking, SSA against the tracks), independently of how long planning takes. Stale inputs
(``staleness.*`` timeouts, :mod:`hdagap_safety.staleness`, on the node's clock) stop the robot
with a deceleration-limited ramp; when no tracks come at all the ramp goes out once per control
period of the node's clock (never on the stamped topic, so it cannot answer a lockstep step),
and each episode of staleness is logged once. A zero ``/cmd_vel`` goes out on shutdown.
With ``publish_stamped_cmd`` (simulation) each command also goes out stamped on
:data:`~hdagap_bringup.graph.STAMPED_CMD_TOPIC`; tracks of a stamp already handled (the lockstep
simulator repeating a step) get the same command again, and tracks stamped earlier than the last
(the clock jumped back: a bag looping) drop the plans and start afresh.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import PointCloud2

from hdagap_bringup.graph import (
    STAMPED_CMD_TOPIC,
    default_parameters,
    goal_of,
    safety_params,
    staleness_params,
)
from hdagap_bringup.node_runtime import GraphNode, run_node
from hdagap_bringup.stack import OdometryBuffer, SafetyCore
from hdagap_msgs_py import codecs
from hdagap_msgs_py.topics import CMD_VEL, GOAL_POSE, ODOM, PLAN, RELIABLE_QOS, TRACKS
from hdagap_msgs_py.types import STOP
from hdagap_msgs_py.wire import s_from_ns


class SafetyNode(GraphNode):
    def __init__(self) -> None:
        super().__init__("safety", default_parameters("safety"))
        model, reference, ssa = safety_params(self.params)
        self.dt_s = self.number("control_period_s")
        self.core = SafetyCore(
            model,
            reference,
            ssa,
            self.dt_s,
            uses_ssa=bool(self.params["use_ssa"]),
            goal_xy_m=goal_of(self.params, "safety"),
            goal_tolerance_m=self.number("goal_tolerance_m"),
            staleness=staleness_params(self.params),
        )
        self.odom_wait_s = self.number("odom_wait_s")
        self.odometry = OdometryBuffer()
        self.tracks: tuple[int, np.ndarray, float] | None = None
        self.last: tuple[int, Twist] | None = None
        self.plan_stamps: deque[int] = deque(maxlen=64)
        self.dropped_tracks = 0
        self.cmd_pub = self.publisher(Twist, CMD_VEL)
        self.stamped_pub = (
            self.publisher(TwistStamped, STAMPED_CMD_TOPIC, RELIABLE_QOS)
            if self.params["publish_stamped_cmd"]
            else None
        )
        self.subscribe(Path, PLAN, self.on_plan)
        self.subscribe(PointCloud2, TRACKS, self.on_tracks)
        self.subscribe(Odometry, ODOM, lambda msg: self.odometry.add(codecs.decode_odometry(msg)))
        self.subscribe(PoseStamped, GOAL_POSE, self.on_goal)

    def on_plan(self, msg: Path) -> None:
        stamp_ns = codecs.ns_of(msg.header.stamp)
        if stamp_ns not in self.plan_stamps:
            self.plan_stamps.append(stamp_ns)
            self.core.offer(codecs.decode_plan(msg, self.dt_s))

    def on_tracks(self, msg: PointCloud2) -> None:
        stamp_ns = codecs.table_stamp_ns(msg)
        if self.last is not None and stamp_ns == self.last[0]:
            self.answer(stamp_ns, self.last[1])
            return
        try:
            tracks = codecs.decode_tracks(msg)
        except ValueError as err:
            self.reject(f"track table rejected: {err}")
            return
        if self.last is not None and stamp_ns < self.last[0]:
            self.get_logger().warn(
                f"tracks stamped {s_from_ns(self.last[0] - stamp_ns):.3f} s before the last: "
                "the clock jumped back, plans dropped"
            )
            self.plan_stamps.clear()
            self.last = None
        if self.tracks is not None:
            self.dropped_tracks += 1
        self.tracks = (stamp_ns, tracks, time.monotonic())

    def answer(self, stamp_ns: int, cmd: Twist) -> None:
        self.cmd_pub.publish(cmd)
        if self.stamped_pub is not None:
            self.stamped_pub.publish(TwistStamped(header=codecs.header(stamp_ns, ""), twist=cmd))

    def on_goal(self, msg: PoseStamped) -> None:
        self.core.set_goal(codecs.decode_goal(msg))

    def poll(self) -> None:
        now_s = s_from_ns(self.get_clock().now().nanoseconds)
        if self.tracks is not None:
            stamp_ns, tracks, received = self.tracks
            stamp_s = s_from_ns(stamp_ns)
            odom = self.odometry.pair(stamp_s)
            if odom is None and time.monotonic() - received >= self.odom_wait_s:
                odom = self.odometry.at_or_before(stamp_s) or self.odometry.latest
                if odom is None:
                    self.tracks = None
            if odom is not None:
                self.tracks = None
                cmd = codecs.encode_twist(self.core.step(stamp_s, odom, tracks, now_s))
                self.report_staleness()
                self.last = (stamp_ns, cmd)
                self.answer(stamp_ns, cmd)
                return
        brake = self.core.idle(now_s)
        self.report_staleness()
        if brake is not None:
            self.cmd_pub.publish(codecs.encode_twist(brake))

    def report_staleness(self) -> None:
        """Log each input that has just gone stale (once per episode of staleness)."""
        timeouts = self.core.staleness.params
        for name in self.core.newly_stale:
            limit = getattr(timeouts, f"{name}_timeout_s")
            what = "the plan is dropped" if name == "plan" else "braking to a stop"
            self.get_logger().warn(f"{name} older than {limit} s: {what}")

    def shutdown(self) -> None:
        self.cmd_pub.publish(codecs.encode_twist(STOP))

    def statistics(self) -> dict[str, Any]:
        counters = dict(self.core.counters.values)
        counters.update({f"safety_{k}": v for k, v in self.core.controller.counters.values.items()})
        counters["safety_dropped_tracks"] = self.dropped_tracks
        counters["safety_rejected_tracks"] = self.rejected_tables
        return {"timings_s": self.core.timings_s, "counters": counters}


def main() -> int:
    return run_node(SafetyNode)


if __name__ == "__main__":
    raise SystemExit(main())
