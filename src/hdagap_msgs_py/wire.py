"""What a value looks like after a trip through its standard ROS message (pure, no rclpy).

The graph's nodes never see the simulator's Python floats: they see what the messages carry.
Times are integer nanoseconds (``builtin_interfaces/Time``), a ``LaserScan`` is float32, and an
``Odometry`` holds the heading as a quaternion and the velocity in ``base_link``. The codecs
(:mod:`hdagap_msgs_py.codecs`) encode and decode with the functions below, and the in-process
stack passes its inputs through the same round trips, so that both see bit-identical numbers
(CDR float64 is exact) and a lockstep graph episode reproduces the in-process one exactly.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from hdagap_msgs_py.types import LaserScanData, Plan, RobotState

NS_PER_S = 1_000_000_000


def ns_from_s(t_s: float) -> int:
    """A time in seconds as integer nanoseconds (rounded to the nearest)."""
    return round(t_s * NS_PER_S)


def s_from_ns(t_ns: int) -> float:
    """Integer nanoseconds as seconds: one correctly rounded division, so ``k * 10^8 ns`` gives
    exactly the double nearest ``k / 10``."""
    return t_ns / NS_PER_S


def wire_time_s(t_s: float) -> float:
    """A time after a trip through ``builtin_interfaces/Time``."""
    return s_from_ns(ns_from_s(t_s))


def float32(x: float) -> float:
    """A float after a trip through a float32 message field."""
    return float(np.float32(x))


def quaternion_from_yaw(yaw_rad: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a rotation by ``yaw_rad`` about +z."""
    half = 0.5 * float(yaw_rad)
    return (0.0, 0.0, math.sin(half), math.cos(half))


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading (rotation about +z, in (-pi, pi]) of any unit quaternion ``(x, y, z, w)``."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def odometry_fields(state: RobotState) -> tuple[int, float, float, float, float, float, float]:
    """What ``nav_msgs/Odometry`` carries of a robot state.

    Returns:
        ``(stamp_ns, x_m, y_m, quaternion z, quaternion w, forward_mps, left_mps)``: pose in
        ``odom``, velocity in ``base_link`` (REP 105's ``child_frame_id``).
    """
    _, _, qz, qw = quaternion_from_yaw(state.yaw_rad)
    forward_mps, left_mps = state.body_velocity()
    return (
        ns_from_s(state.stamp_s),
        float(state.x_m),
        float(state.y_m),
        qz,
        qw,
        float(forward_mps),
        float(left_mps),
    )


def state_from_odometry(
    stamp_ns: int,
    x_m: float,
    y_m: float,
    quaternion_xyzw: tuple[float, float, float, float],
    forward_mps: float,
    left_mps: float,
) -> RobotState:
    """The robot state an ``Odometry`` describes (velocity turned back into ``odom``)."""
    yaw = yaw_from_quaternion(*quaternion_xyzw)
    c, s = math.cos(yaw), math.sin(yaw)
    return RobotState(
        x_m=x_m,
        y_m=y_m,
        yaw_rad=yaw,
        vx_mps=c * forward_mps - s * left_mps,
        vy_mps=s * forward_mps + c * left_mps,
        stamp_s=s_from_ns(stamp_ns),
    )


def wire_state(state: RobotState) -> RobotState:
    """A robot state after a trip through ``nav_msgs/Odometry``."""
    stamp_ns, x, y, qz, qw, forward, left = odometry_fields(state)
    return state_from_odometry(stamp_ns, x, y, (0.0, 0.0, qz, qw), forward, left)


def wire_scan(scan: LaserScanData) -> LaserScanData:
    """A scan after a trip through ``sensor_msgs/LaserScan`` (float32 angles and ranges)."""
    return replace(
        scan,
        stamp_s=wire_time_s(scan.stamp_s),
        angle_min_rad=float32(scan.angle_min_rad),
        angle_increment_rad=float32(scan.angle_increment_rad),
        range_min_m=float32(scan.range_min_m),
        range_max_m=float32(scan.range_max_m),
        ranges_m=np.asarray(scan.ranges_m, dtype=np.float32).astype(np.float64),
    )


def wire_plan(plan: Plan) -> Plan:
    """A plan after a trip through ``nav_msgs/Path`` (stamps in nanoseconds)."""
    return Plan(
        stamp_s=wire_time_s(plan.stamp_s),
        dt_s=s_from_ns(ns_from_s(plan.dt_s)),
        positions_m=np.array(plan.positions_m, dtype=np.float64),
    )
