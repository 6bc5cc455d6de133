"""Codecs: every typed table and message conversion survives CDR, bit for bit.

Each value goes pure type -> ROS message -> CDR bytes -> ROS message -> pure type, and must equal
what :mod:`hdagap_msgs_py.wire` says a trip through the message does (the model the in-process
stack uses): that equality is what makes a lockstep graph episode equal the in-process one.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, Twist
from hypothesis import given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry, Path
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan, PointCloud2

from hdagap_msgs_py import codecs, wire
from hdagap_msgs_py.types import (
    GROUND_TRUTH_DTYPE,
    TRACK_DTYPE,
    LaserScanData,
    Plan,
    RobotState,
    SafeDistances,
    VelocityCommand,
    empty_tracks,
)
from hdagap_tracking.uncertainty import UncertaintyParams, robust_safe_distances

RNG = np.random.default_rng(20221206)


def cdr_round_trip(msg: Any) -> Any:
    return deserialize_message(serialize_message(msg), type(msg))


def random_tracks(n: int) -> np.ndarray:
    tracks = empty_tracks(n)
    tracks["id"] = RNG.choice(2**32 - 1, size=n, replace=False)
    for name in ("x", "y", "vx", "vy", "radius"):
        tracks[name] = RNG.normal(size=n)
    a = RNG.normal(size=(n, 4, 4))
    tracks["cov"] = a @ np.swapaxes(a, 1, 2)
    return tracks


# --- typed tables -------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [0, 1, 7])
def test_tracks_round_trip_bit_exact(n: int) -> None:
    tracks = random_tracks(n)
    msg = cdr_round_trip(codecs.encode_tracks(tracks, 1_234_500_000))
    decoded = codecs.decode_tracks(msg)
    assert decoded.dtype == TRACK_DTYPE
    assert decoded.tobytes() == tracks.tobytes()
    assert codecs.table_stamp_ns(msg) == 1_234_500_000
    assert msg.header.frame_id == "odom" and msg.width == n and msg.height == 1


def test_tracks_table_names_every_column() -> None:
    names = [f.name for f in codecs.encode_tracks(random_tracks(2), 0).fields]
    assert names[:6] == ["id", "x", "y", "vx", "vy", "radius"]
    assert names[6:] == [f"cov_{i}{j}" for i in range(4) for j in range(4)]
    offsets = [f.offset for f in codecs.encode_tracks(random_tracks(2), 0).fields]
    assert offsets == sorted(offsets) and offsets[-1] == TRACK_DTYPE.itemsize - 8


@pytest.mark.parametrize("n", [0, 3])
def test_ground_truth_round_trip(n: int) -> None:
    agents = np.zeros(n, dtype=GROUND_TRUTH_DTYPE)
    agents["id"] = np.arange(n) + 40
    agents["x"], agents["vy"], agents["radius"] = RNG.normal(size=n), RNG.normal(size=n), 0.05
    decoded = codecs.decode_ground_truth(cdr_round_trip(codecs.encode_ground_truth(agents, 7)))
    assert decoded.tobytes() == agents.tobytes()


@pytest.mark.parametrize("n_tracks", [0, 1, 5])
def test_safe_distances_round_trip(n_tracks: int) -> None:
    params = UncertaintyParams(horizon_steps=35, dt_s=0.1)
    safe = robust_safe_distances(random_tracks(n_tracks), params, wire.wire_time_s(12.3))
    msg = cdr_round_trip(codecs.encode_safe_distances(safe))
    decoded = codecs.decode_safe_distances(msg, dt_s=0.1)
    assert decoded.stamp_s == safe.stamp_s and decoded.dt_s == safe.dt_s
    assert decoded.replan_step == safe.replan_step
    np.testing.assert_array_equal(decoded.track_ids, safe.track_ids)
    assert decoded.d_safe_m.shape == (n_tracks, 36)
    assert decoded.d_safe_m.tobytes() == safe.d_safe_m.tobytes()
    names = [f.name for f in msg.fields]
    assert (
        names[:2] == ["id", "replan_step"] and names[2] == "d_safe_00" and names[-1] == "d_safe_35"
    )


def test_empty_safe_distances_replan_at_the_horizon() -> None:
    empty = SafeDistances.empty(4.0, 0.1, 30)
    decoded = codecs.decode_safe_distances(cdr_round_trip(codecs.encode_safe_distances(empty)), 0.1)
    assert decoded.replan_step == 30 and decoded.d_safe_m.shape == (0, 31)


def test_safe_distances_keep_a_wall_clock_stamp_exactly() -> None:
    stamp_ns = 1_765_432_109_876_543_211  # more digits than a float64 of seconds holds
    safe = SafeDistances.empty(wire.s_from_ns(stamp_ns), 0.1, 3)
    assert codecs.table_stamp_ns(codecs.encode_safe_distances(safe, stamp_ns)) == stamp_ns


def test_decode_table_rejects_a_different_layout() -> None:
    msg = codecs.encode_ground_truth(np.zeros(2, dtype=GROUND_TRUTH_DTYPE), 0)
    with pytest.raises(ValueError, match="do not match"):
        codecs.decode_tracks(msg)
    msg.data = msg.data[:-1]
    with pytest.raises(ValueError, match="bytes"):
        codecs.decode_ground_truth(msg)


def test_table_layout_rejects_padded_and_unsupported_dtypes() -> None:
    with pytest.raises(ValueError, match="padded"):
        codecs.table_fields(
            np.dtype({"names": ["a", "b"], "formats": ["u1", "f8"], "offsets": [0, 8]})
        )
    with pytest.raises(ValueError, match="PointField"):
        codecs.table_fields(np.dtype([("a", np.complex128)]))
    with pytest.raises(ValueError, match="structured"):
        codecs.table_fields(np.dtype(np.float64))


def test_big_endian_tables_decode() -> None:
    agents = np.zeros(2, dtype=GROUND_TRUTH_DTYPE)
    agents["id"], agents["x"] = [1, 2], [0.5, -0.25]
    msg = codecs.encode_ground_truth(agents, 0)
    msg.is_bigendian = True
    msg.data = agents.astype(GROUND_TRUTH_DTYPE.newbyteorder(">")).tobytes()
    assert codecs.decode_ground_truth(msg).tobytes() == agents.tobytes()


def test_rosbags_reads_the_table_columns_by_name() -> None:
    """An independent reader sees the same self-describing table."""
    tracks = random_tracks(3)
    raw = serialize_message(codecs.encode_tracks(tracks, 5))
    cloud = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(raw, "sensor_msgs/msg/PointCloud2")
    field = {f.name: f.offset for f in cloud.fields}
    rows = np.frombuffer(bytes(cloud.data), dtype=np.uint8).reshape(3, cloud.point_step)
    x = rows[:, field["x"] : field["x"] + 8].copy().view(np.float64).ravel()
    cov_23 = rows[:, field["cov_23"] : field["cov_23"] + 8].copy().view(np.float64).ravel()
    np.testing.assert_array_equal(x, tracks["x"])
    np.testing.assert_array_equal(cov_23, tracks["cov"][:, 2, 3])


# --- messages -----------------------------------------------------------------------------------


def test_scan_round_trip_is_the_wire_model() -> None:
    ranges = np.concatenate([RNG.uniform(0.0, 0.2, 357), [np.inf, np.nan, 0.2]])
    scan = LaserScanData(0.30000000000000004, -math.pi, 2 * math.pi / 360, 0.0, 0.2, ranges)
    decoded = codecs.decode_scan(cdr_round_trip(codecs.encode_scan(scan, scan_time_s=0.1)))
    expected = wire.wire_scan(scan)
    assert decoded.stamp_s == expected.stamp_s == 0.3
    for name in ("angle_min_rad", "angle_increment_rad", "range_min_m", "range_max_m", "frame_id"):
        assert getattr(decoded, name) == getattr(expected, name)
    np.testing.assert_array_equal(decoded.ranges_m, expected.ranges_m)  # inf and NaN included
    assert np.abs(decoded.ranges_m[:357] - ranges[:357]).max() < 1e-7


finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    x=finite,
    y=finite,
    yaw=st.floats(-math.pi, math.pi),
    vx=st.floats(-1.0, 1.0),
    vy=st.floats(-1.0, 1.0),
    step=st.integers(0, 10**6),
)
def test_odometry_round_trip_is_the_wire_model(
    x: float, y: float, yaw: float, vx: float, vy: float, step: int
) -> None:
    state = RobotState(x, y, yaw, vx, vy, stamp_s=step * 0.1)
    decoded = codecs.decode_odometry(cdr_round_trip(codecs.encode_odometry(state, 0.3)))
    assert decoded == wire.wire_state(state)
    assert decoded.x_m == x and decoded.y_m == y
    assert math.isclose(math.remainder(decoded.yaw_rad - yaw, 2 * math.pi), 0.0, abs_tol=1e-12)
    assert math.isclose(decoded.vx_mps, vx, abs_tol=1e-12) and math.isclose(
        decoded.vy_mps, vy, abs_tol=1e-12
    )


def test_odometry_frames_and_twist_in_base_link() -> None:
    state = RobotState(1.0, 2.0, math.pi / 2, 0.0, 0.02, stamp_s=3.0)
    msg = codecs.encode_odometry(state, yaw_rate_radps=0.5)
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
    assert math.isclose(msg.twist.twist.linear.x, 0.02) and abs(msg.twist.twist.linear.y) < 1e-15
    assert msg.twist.twist.angular.z == 0.5 and codecs.ns_of(msg.header.stamp) == 3_000_000_000


def test_general_quaternion_heading() -> None:
    """Odometry from a robot may carry any unit quaternion (here 0.3 rad of roll as well)."""
    yaw, roll = 0.7, 0.3
    cy, sy, cr, sr = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(roll / 2), math.sin(roll / 2)
    q = (sr * cy, sr * sy, cr * sy, cr * cy)  # q_yaw * q_roll
    assert math.isclose(wire.yaw_from_quaternion(*q), yaw, abs_tol=1e-12)


def test_plan_round_trip_is_the_wire_model() -> None:
    positions = np.cumsum(RNG.normal(scale=0.002, size=(31, 2)), axis=0)
    plan = Plan(stamp_s=0.30000000000000004 + 0.5, dt_s=0.1, positions_m=positions)
    msg = cdr_round_trip(codecs.encode_plan(plan))
    decoded = codecs.decode_plan(msg, dt_s=0.25)
    expected = wire.wire_plan(plan)
    assert decoded.stamp_s == expected.stamp_s and decoded.dt_s == expected.dt_s == 0.1
    assert decoded.positions_m.tobytes() == positions.tobytes()
    stamps = [codecs.ns_of(p.header.stamp) for p in msg.poses]
    assert stamps == [800_000_000 + i * 100_000_000 for i in range(31)]
    assert msg.header.frame_id == "odom"


def test_short_plans() -> None:
    one = codecs.decode_plan(codecs.encode_plan(Plan(1.0, 0.1, np.array([[0.1, 0.2]]))), dt_s=0.1)
    assert one.positions_m.shape == (1, 2) and one.dt_s == 0.1
    empty = codecs.decode_plan(Path(), dt_s=0.1)
    assert empty.positions_m.shape == (0, 2)


def test_twist_goal_and_clock() -> None:
    cmd = VelocityCommand(0.019, -0.001, 1.5)
    assert codecs.decode_twist(cdr_round_trip(codecs.encode_twist(cmd))) == cmd
    goal = cdr_round_trip(codecs.encode_goal((0.35, 0.95), 0))
    assert isinstance(goal, PoseStamped) and codecs.decode_goal(goal) == (0.35, 0.95)
    assert goal.header.frame_id == "odom" and goal.pose.orientation.w == 1.0
    clock = cdr_round_trip(codecs.encode_clock(123_456_789_012))
    assert isinstance(clock, Clock) and codecs.decode_clock(clock) == 123_456_789_012
    assert (clock.clock.sec, clock.clock.nanosec) == (123, 456_789_012)


@pytest.mark.parametrize("step", [0, 1, 3, 7, 1093, 3499])
def test_sim_times_are_exact_in_nanoseconds(step: int) -> None:
    t_s = step * 0.1
    assert wire.ns_from_s(t_s) == step * 100_000_000
    assert wire.wire_time_s(t_s) == step / 10
    assert wire.wire_time_s(wire.wire_time_s(t_s)) == wire.wire_time_s(t_s)


def test_message_types() -> None:
    assert isinstance(codecs.encode_scan(LaserScanData(0, 0, 1, 0, 1, np.ones(3))), LaserScan)
    assert isinstance(codecs.encode_odometry(RobotState(0, 0, 0, 0, 0)), Odometry)
    assert isinstance(codecs.encode_tracks(empty_tracks(), 0), PointCloud2)
    assert isinstance(codecs.encode_twist(VelocityCommand()), Twist)


def test_table_fields_are_fresh_objects_and_encoding_is_unaffected_by_their_mutation() -> None:
    fields = codecs.table_fields(TRACK_DTYPE)
    assert [f.name for f in fields][:6] == ["id", "x", "y", "vx", "vy", "radius"]
    assert fields[6].name == "cov_00" and fields[-1].name == "cov_33" and len(fields) == 22
    fields[0].name = "changed"
    tracks = np.zeros(3, dtype=TRACK_DTYPE)
    tracks["id"] = [4, 5, 6]
    msg = codecs.encode_tracks(tracks, 7)
    assert msg.fields[0].name == "id"
    assert codecs.decode_tracks(msg)["id"].tolist() == [4, 5, 6]
