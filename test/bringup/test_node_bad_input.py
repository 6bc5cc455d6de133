"""The tracking, planner and safety nodes on bad messages and stale inputs, in this process.

The nodes are built on a free ROS domain and their callbacks are called directly with the
messages (no transport is needed to test what a node does with what it receives); what they
publish is captured.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import rclpy
from sensor_msgs.msg import LaserScan

from hdagap_bringup.orchestrator import free_domain_id
from hdagap_msgs_py import codecs
from hdagap_msgs_py.types import LaserScanData, Plan, RobotState, empty_tracks
from hdagap_msgs_py.wire import s_from_ns
from hdagap_planner.node import PlannerNode
from hdagap_safety.node import SafetyNode
from hdagap_sim.lidar import cast_scan
from hdagap_tracking.node import TrackingNode
from hdagap_tracking.uncertainty import UncertaintyParams, robust_safe_distances


@pytest.fixture
def ros() -> Iterator[None]:
    with free_domain_id() as domain:
        rclpy.init(args=[], domain_id=domain)
        try:
            yield
        finally:
            rclpy.try_shutdown()


def _capture(node: Any, name: str) -> list[Any]:
    sent: list[Any] = []
    setattr(node, name, SimpleNamespace(publish=sent.append))
    return sent


def _scan_msg(t: float, **changes: Any) -> LaserScan:
    scan = cast_scan(
        (0.0, 0.0),
        0.0,
        np.array([[0.1, 0.05]]),
        0.05,
        n_beams=360,
        range_max_m=0.2,
        noise_sigma_m=0.0,
        rng=np.random.default_rng(0),
        stamp_s=t,
    )
    fields = {**scan.__dict__, **changes}
    return codecs.encode_scan(LaserScanData(**fields))


def test_tracking_node_answers_every_bad_scan(ros: None) -> None:
    node = TrackingNode()
    try:
        published = _capture(node, "tracks_pub")
        stamps = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.2, 0.3]  # then a bag loop
        bad = {
            0.5: {"ranges_m": np.zeros(0)},
            0.6: {"angle_increment_rad": math.nan},
            0.7: {"ranges_m": np.full(360, np.nan), "frame_id": "laser"},
        }
        for t in stamps:
            node.on_odom(codecs.encode_odometry(RobotState(0.0, 0.0, 0.0, 0.0, 0.0, t)))
            node.on_scan(_scan_msg(t, **bad.get(t, {})))
            node.poll()
        stamps_out = [codecs.table_stamp_ns(m) for m in published]
        assert stamps_out == [round(t * 1e9) for t in stamps]
        counters = node.statistics()["counters"]
        assert counters["scan.empty_scan"] == 1
        assert counters["scan.bad_geometry"] == 1
        assert counters["scan.nan_range"] == 1 and counters["scan.unexpected_frame"] == 1
        assert counters["scan.time_backwards"] == 1
        assert counters["tracker_tracker.time_reset"] == 1
        # The confirmed track coasted through the three bad scans; the loop reset it.
        assert len(codecs.decode_tracks(published[6])) == 1
        assert len(codecs.decode_tracks(published[7])) == 0
        assert node.limiter.suppressed == {}
    finally:
        node.destroy_node()


def test_safety_node_brakes_when_the_tracks_stop(ros: None) -> None:
    node = SafetyNode()
    try:
        commands = _capture(node, "cmd_pub")
        now = node.get_clock().now().nanoseconds
        plan = np.arange(31)[:, None] * np.array([0.002, 0.0])
        node.core.offer(Plan(s_from_ns(now), 0.1, plan))
        for k in range(3):
            stamp = now + k * 100_000_000
            # Seconds as the codecs make them (int / int, correctly rounded: not stamp / 1e9).
            state = RobotState(0.0, 0.0, 0.0, 0.02, 0.0, s_from_ns(stamp))
            node.odometry.add(state)
            node.on_tracks(codecs.encode_tracks(empty_tracks(), stamp))
            node.poll()
        assert [c.linear.x for c in commands] == pytest.approx([0.02] * 3)
        # No more tracks: after scan_timeout_s of the node's clock the node brakes by itself.
        deadline = time.monotonic() + 5.0
        while len(commands) < 5 and time.monotonic() < deadline:
            time.sleep(0.02)
            node.poll()
        ramp = commands[3:]
        assert [c.linear.x for c in ramp] == pytest.approx([0.01, 0.0])
        assert all(c.angular.z == 0.0 for c in ramp)
        counters = node.statistics()["counters"]
        assert counters["stale_scan"] == 1 and counters["stale_stop_steps"] == 2
    finally:
        node.destroy_node()


def test_planner_node_plans_again_after_the_clock_jumps_back(ros: None) -> None:
    node = PlannerNode()
    try:
        plans = _capture(node, "plan_pub")
        node.on_goal(codecs.encode_goal((0.0, 1.0), 0))
        analysis = UncertaintyParams(horizon_steps=35, dt_s=0.1)
        for k in [*range(1, 8), 1, 2]:  # a bag loop after step 7
            stamp = k * 100_000_000
            node.odometry.add(RobotState(0.0, -0.9, 0.0, 0.0, 0.0, s_from_ns(stamp)))
            tracks = empty_tracks()
            node.on_safe_distances(
                codecs.encode_safe_distances(
                    robust_safe_distances(tracks, analysis, s_from_ns(stamp)), stamp
                )
            )
            node.on_tracks(codecs.encode_tracks(tracks, stamp))
            node.poll()
        # Plans start at steps 1 and 6 (every 5 steps), and at step 1 again after the loop.
        starts = [round(codecs.ns_of(p.header.stamp) / 1e8) - 5 for p in plans]
        assert starts == [1, 6, 1]
        assert node.core.counters.values["time_reset"] == 1
    finally:
        node.destroy_node()
