"""Codecs between the pure types of :mod:`hdagap_msgs_py.types` and standard ROS 2 messages.

The only module of the contract that imports ROS message classes: nodes, the orchestrator and
tests use it; the algorithm packages and the in-process benchmark never do. Numbers are converted
with :mod:`hdagap_msgs_py.wire`, which the in-process stack uses too.

Typed tables. A numpy structured array travels as a ``sensor_msgs/PointCloud2`` of one row per
record (``height = 1``), one ``PointField`` per scalar column. A sub-array column is flattened
into one field per element, named with its zero-padded indices (``cov`` of shape (4, 4) becomes
``cov_00`` ... ``cov_33``; ``d_safe`` of shape (36,) becomes ``d_safe_00`` ... ``d_safe_35``), in
memory order, so the packed rows are the array's own bytes: :func:`encode_table` and
:func:`decode_table` are one copy each, and Foxglove and ``rosbags`` read the columns by name.
"""

from __future__ import annotations

import array
import functools
import sys
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Twist
from nav_msgs.msg import Odometry, Path
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan, PointCloud2, PointField
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from hdagap_msgs_py.markers import MarkerKey, MarkerSpec
from hdagap_msgs_py.topics import FRAME_BASE_LINK, FRAME_BASE_SCAN, FRAME_ODOM
from hdagap_msgs_py.types import (
    GROUND_TRUTH_DTYPE,
    TRACK_DTYPE,
    LaserScanData,
    Plan,
    RobotState,
    SafeDistances,
    VelocityCommand,
)
from hdagap_msgs_py.wire import (
    NS_PER_S,
    ns_from_s,
    odometry_fields,
    quaternion_from_yaw,
    s_from_ns,
    state_from_odometry,
)

_POINT_FIELD_TYPES: dict[np.dtype, int] = {
    np.dtype(np.int8): PointField.INT8,
    np.dtype(np.uint8): PointField.UINT8,
    np.dtype(np.int16): PointField.INT16,
    np.dtype(np.uint16): PointField.UINT16,
    np.dtype(np.int32): PointField.INT32,
    np.dtype(np.uint32): PointField.UINT32,
    np.dtype(np.float32): PointField.FLOAT32,
    np.dtype(np.float64): PointField.FLOAT64,
}


# --- time -------------------------------------------------------------------------------------


def time_msg(stamp_ns: int) -> Time:
    """``builtin_interfaces/Time`` of integer nanoseconds (>= 0)."""
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def ns_of(stamp: Time) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def header(stamp_ns: int, frame_id: str) -> Header:
    return Header(stamp=time_msg(stamp_ns), frame_id=frame_id)


def encode_clock(stamp_ns: int) -> Clock:
    return Clock(clock=time_msg(stamp_ns))


def decode_clock(msg: Clock) -> int:
    """The clock's time, integer nanoseconds."""
    return ns_of(msg.clock)


# --- typed tables -----------------------------------------------------------------------------


FieldSpec = tuple[str, int, int, int]
"""One ``PointField`` as data: name, offset, datatype, count."""


@functools.lru_cache(maxsize=64)
def table_layout(dtype: np.dtype) -> tuple[FieldSpec, ...]:
    """The ``PointField`` layout of a packed structured dtype (sub-arrays flattened), as data.

    Cached per dtype: the codecs of every message of a topic share it.

    Raises:
        ValueError: the dtype is not structured, is padded, or has a column type PointCloud2
            cannot describe.
    """
    if dtype.names is None or dtype.fields is None:
        raise ValueError(f"a typed table needs a structured dtype, not {dtype}")
    fields: list[FieldSpec] = []
    end = 0
    for name in dtype.names:
        column, offset = dtype.fields[name][:2]
        base = column.base.newbyteorder("=")
        if base not in _POINT_FIELD_TYPES:
            raise ValueError(f"column {name!r}: {column.base} has no PointField type")
        if offset != end:
            raise ValueError(f"column {name!r}: the dtype is padded (offset {offset}, not {end})")
        datatype = _POINT_FIELD_TYPES[base]
        if column.shape:
            widths = [len(str(n - 1)) for n in column.shape]
            for flat, index in enumerate(np.ndindex(column.shape)):
                suffix = "".join(f"{i:0{w}d}" for i, w in zip(index, widths, strict=True))
                fields.append((f"{name}_{suffix}", offset + flat * base.itemsize, datatype, 1))
        else:
            fields.append((name, offset, datatype, 1))
        end = offset + column.itemsize
    return tuple(fields)


def table_fields(dtype: np.dtype) -> list[PointField]:
    """The ``PointField`` layout of a packed structured dtype (new objects; see
    :func:`table_layout`)."""
    return [
        PointField(name=name, offset=offset, datatype=datatype, count=count)
        for name, offset, datatype, count in table_layout(dtype)
    ]


@functools.lru_cache(maxsize=64)
def _shared_fields(dtype: np.dtype) -> tuple[PointField, ...]:
    # Building some twenty PointField objects per message cost more than the rest of encoding
    # and decoding a track table together (about 55 us of 70); the tables :func:`encode_table`
    # makes share these, read-only.
    return tuple(table_fields(dtype))


def encode_table(table: np.ndarray, stamp_ns: int, frame_id: str) -> PointCloud2:
    """A structured array as a PointCloud2 typed table (one row per record).

    The message's ``PointField`` objects are shared by every table of the same dtype: treat
    them as read-only (they are copied into the middleware when the message is published)."""
    rows = np.ascontiguousarray(table)
    msg = PointCloud2()
    msg.header = header(stamp_ns, frame_id)
    msg.height = 1
    msg.width = len(rows)
    msg.fields = list(_shared_fields(rows.dtype))
    msg.is_bigendian = sys.byteorder == "big"
    msg.point_step = rows.dtype.itemsize
    msg.row_step = rows.dtype.itemsize * len(rows)
    msg.data = array.array("B", rows.tobytes())
    msg.is_dense = True
    return msg


def decode_table(msg: PointCloud2, dtype: np.dtype) -> np.ndarray:
    """The structured array a PointCloud2 typed table carries (a copy, native byte order).

    Raises:
        ValueError: the message's fields or sizes are not those of ``dtype``.
    """
    expected = table_layout(dtype)
    actual = tuple((f.name, f.offset, f.datatype, f.count) for f in msg.fields)
    if actual != expected:
        raise ValueError(
            f"PointCloud2 fields {[f[0] for f in actual]} do not match the table layout "
            f"{[f[0] for f in expected]}"
        )
    n = msg.height * msg.width
    if msg.point_step != dtype.itemsize or len(msg.data) != n * dtype.itemsize:
        raise ValueError(
            f"PointCloud2 of {n} rows has point_step {msg.point_step} and {len(msg.data)} bytes; "
            f"the table needs {dtype.itemsize} bytes a row"
        )
    wire_dtype = dtype.newbyteorder(">" if msg.is_bigendian else "<")
    return np.frombuffer(msg.data, dtype=wire_dtype, count=n).astype(dtype)


def table_stamp_ns(msg: PointCloud2) -> int:
    return ns_of(msg.header.stamp)


def encode_tracks(tracks: np.ndarray, stamp_ns: int) -> PointCloud2:
    """``/hdagap/tracks``: a :data:`TRACK_DTYPE` table in ``odom``."""
    return encode_table(tracks, stamp_ns, FRAME_ODOM)


def decode_tracks(msg: PointCloud2) -> np.ndarray:
    return decode_table(msg, TRACK_DTYPE)


def encode_ground_truth(agents: np.ndarray, stamp_ns: int) -> PointCloud2:
    """``/hdagap/ground_truth``: a :data:`GROUND_TRUTH_DTYPE` table in ``odom``."""
    return encode_table(agents.astype(GROUND_TRUTH_DTYPE, copy=False), stamp_ns, FRAME_ODOM)


def decode_ground_truth(msg: PointCloud2) -> np.ndarray:
    return decode_table(msg, GROUND_TRUTH_DTYPE)


def safe_distance_dtype(horizon_steps: int) -> np.dtype:
    """Rows of ``/hdagap/safe_distances``: track id, the analysis' replan step ``k`` (the same in
    every row) and ``d_safe`` at horizon steps ``0..N``."""
    return np.dtype(
        [
            ("id", np.uint32),
            ("replan_step", np.uint32),
            ("d_safe", np.float64, (horizon_steps + 1,)),
        ]
    )


def encode_safe_distances(safe: SafeDistances, stamp_ns: int | None = None) -> PointCloud2:
    """``/hdagap/safe_distances`` as a typed table, stamped with the tracks' time.

    Args:
        safe: the analysis.
        stamp_ns: the stamp of the tracks it was made from (default: ``safe.stamp_s``). Pass
            it for wall-clock times, whose nanoseconds a float64 of seconds does not hold.
    """
    n_tracks, n_steps = safe.d_safe_m.shape
    table = np.empty(n_tracks, dtype=safe_distance_dtype(n_steps - 1))
    table["id"] = safe.track_ids
    table["replan_step"] = safe.replan_step
    table["d_safe"] = safe.d_safe_m
    stamp_ns = ns_from_s(safe.stamp_s) if stamp_ns is None else stamp_ns
    return encode_table(table, stamp_ns, FRAME_ODOM)


def decode_safe_distances(msg: PointCloud2, dt_s: float) -> SafeDistances:
    """The safe distances of a ``/hdagap/safe_distances`` table.

    Args:
        msg: the table. Its ``d_safe_*`` columns give the horizon ``N``; with no rows the replan
            step is ``N`` (nothing bounds the prediction).
        dt_s: the horizon step, which by contract is the planner's (the control step).
    """
    horizon = sum(1 for f in msg.fields if f.name.startswith("d_safe_")) - 1
    if horizon < 0:
        raise ValueError("a safe-distance table needs d_safe_* columns")
    table = decode_table(msg, safe_distance_dtype(horizon))
    return SafeDistances(
        stamp_s=s_from_ns(ns_of(msg.header.stamp)),
        dt_s=dt_s,
        track_ids=table["id"].copy(),
        d_safe_m=table["d_safe"].reshape(len(table), horizon + 1).copy(),
        replan_step=int(table["replan_step"][0]) if len(table) else horizon,
    )


# --- sensors and commands ----------------------------------------------------------------------


def encode_scan(scan: LaserScanData, scan_time_s: float = 0.0) -> LaserScan:
    """``/scan``: float32 ranges and angles (``inf`` for no return, NaN for an invalid beam)."""
    ranges = np.asarray(scan.ranges_m, dtype=np.float32)
    msg = LaserScan()
    msg.header = header(ns_from_s(scan.stamp_s), scan.frame_id)
    msg.angle_min = scan.angle_min_rad
    msg.angle_max = scan.angle_max_rad
    msg.angle_increment = scan.angle_increment_rad
    msg.time_increment = 0.0
    msg.scan_time = scan_time_s
    msg.range_min = scan.range_min_m
    msg.range_max = scan.range_max_m
    msg.ranges = array.array("f", ranges.tobytes())
    return msg


def decode_scan(msg: LaserScan) -> LaserScanData:
    return LaserScanData(
        stamp_s=s_from_ns(ns_of(msg.header.stamp)),
        angle_min_rad=msg.angle_min,
        angle_increment_rad=msg.angle_increment,
        range_min_m=msg.range_min,
        range_max_m=msg.range_max,
        ranges_m=np.frombuffer(msg.ranges, dtype=np.float32).astype(np.float64),
        frame_id=msg.header.frame_id or FRAME_BASE_SCAN,
    )


def encode_odometry(
    state: RobotState,
    yaw_rate_radps: float = 0.0,
    frame_id: str = FRAME_ODOM,
    child_frame_id: str = FRAME_BASE_LINK,
) -> Odometry:
    """``/odom``: pose in ``odom``, twist in ``base_link`` (REP 105)."""
    stamp_ns, x, y, qz, qw, forward, left = odometry_fields(state)
    msg = Odometry()
    msg.header = header(stamp_ns, frame_id)
    msg.child_frame_id = child_frame_id
    msg.pose.pose = Pose(position=Point(x=x, y=y), orientation=Quaternion(z=qz, w=qw))
    msg.twist.twist.linear.x = forward
    msg.twist.twist.linear.y = left
    msg.twist.twist.angular.z = yaw_rate_radps
    return msg


def decode_odometry(msg: Odometry) -> RobotState:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    v = msg.twist.twist.linear
    return state_from_odometry(ns_of(msg.header.stamp), p.x, p.y, (q.x, q.y, q.z, q.w), v.x, v.y)


def encode_twist(cmd: VelocityCommand) -> Twist:
    """``/cmd_vel`` in ``base_link``."""
    msg = Twist()
    msg.linear.x = cmd.linear_x_mps
    msg.linear.y = cmd.linear_y_mps
    msg.angular.z = cmd.angular_z_radps
    return msg


def decode_twist(msg: Twist) -> VelocityCommand:
    return VelocityCommand(msg.linear.x, msg.linear.y, msg.angular.z)


def encode_goal(
    goal_xy_m: tuple[float, float], stamp_ns: int, frame_id: str = FRAME_ODOM
) -> PoseStamped:
    """``/goal_pose`` (the RViz / Foxglove convention), heading unspecified (identity)."""
    msg = PoseStamped()
    msg.header = header(stamp_ns, frame_id)
    msg.pose.position.x, msg.pose.position.y = float(goal_xy_m[0]), float(goal_xy_m[1])
    msg.pose.orientation.w = 1.0
    return msg


def decode_goal(msg: PoseStamped) -> tuple[float, float]:
    return (msg.pose.position.x, msg.pose.position.y)


# --- plans -------------------------------------------------------------------------------------


def encode_plan(plan: Plan, frame_id: str = FRAME_ODOM) -> Path:
    """``/hdagap/plan``: waypoint ``i`` stamped ``stamp + i * dt``, heading along the path.

    The header stamp is the plan's first time, which is when it takes over.
    """
    stamp_ns, dt_ns = ns_from_s(plan.stamp_s), ns_from_s(plan.dt_s)
    positions = np.asarray(plan.positions_m, dtype=np.float64)
    steps = np.diff(positions, axis=0)
    headings = np.arctan2(steps[:, 1], steps[:, 0]) if len(steps) else np.zeros(0)
    msg = Path()
    msg.header = header(stamp_ns, frame_id)
    poses = []
    for i, (x, y) in enumerate(positions.tolist()):
        yaw = float(headings[min(i, len(headings) - 1)]) if len(headings) else 0.0
        _, _, qz, qw = quaternion_from_yaw(yaw)
        pose = PoseStamped()
        pose.header = header(stamp_ns + i * dt_ns, frame_id)
        pose.pose = Pose(position=Point(x=x, y=y), orientation=Quaternion(z=qz, w=qw))
        poses.append(pose)
    msg.poses = poses
    return msg


def decode_plan(msg: Path, dt_s: float) -> Plan:
    """The plan a Path carries; ``dt_s`` serves only when fewer than two poses give the step."""
    poses = msg.poses
    if len(poses) >= 2:
        dt_s = s_from_ns(ns_of(poses[1].header.stamp) - ns_of(poses[0].header.stamp))
    positions = np.array([(p.pose.position.x, p.pose.position.y) for p in poses], dtype=np.float64)
    return Plan(
        stamp_s=s_from_ns(ns_of(msg.header.stamp)),
        dt_s=dt_s,
        positions_m=positions.reshape(len(poses), 2),
    )


# --- markers -----------------------------------------------------------------------------------

_MARKER_TYPES = {
    "line_strip": Marker.LINE_STRIP,
    "line_list": Marker.LINE_LIST,
    "disc": Marker.CYLINDER,
    "arrow": Marker.ARROW,
}

DISC_THICKNESS_M = 0.001
"""Height of the flat cylinders that draw discs and ellipses."""


def encode_marker(spec: MarkerSpec, stamp_ns: int, frame_id: str = FRAME_ODOM) -> Marker:
    """One ``ADD`` marker (which replaces a marker of the same namespace and id)."""
    m = Marker()
    m.header = header(stamp_ns, frame_id)
    m.ns, m.id, m.type, m.action = spec.ns, spec.id, _MARKER_TYPES[spec.kind], Marker.ADD
    m.color = ColorRGBA(r=spec.rgba[0], g=spec.rgba[1], b=spec.rgba[2], a=spec.rgba[3])
    if spec.kind == "disc":
        x, y = spec.points_xy_m[0]
        _, _, qz, qw = quaternion_from_yaw(spec.angle_rad)
        m.pose = Pose(position=Point(x=float(x), y=float(y)), orientation=Quaternion(z=qz, w=qw))
        m.scale.x, m.scale.y, m.scale.z = spec.scale_m[0], spec.scale_m[1], DISC_THICKNESS_M
        return m
    m.pose.orientation.w = 1.0
    m.points = [Point(x=float(x), y=float(y)) for x, y in spec.points_xy_m]
    m.scale.x = spec.scale_m[0]
    if spec.kind == "arrow":
        # Points given: x is the shaft diameter, y the head diameter, z the head length.
        m.scale.y, m.scale.z = spec.scale_m[1], spec.scale_m[1]
    return m


def encode_markers(
    markers: Sequence[MarkerSpec],
    deleted: Sequence[MarkerKey],
    stamp_ns: int,
    frame_id: str = FRAME_ODOM,
) -> MarkerArray:
    """A ``MarkerArray``: a ``DELETE`` per vanished ``(namespace, id)``, then the markers."""
    deletes = []
    for ns, marker_id in deleted:
        m = Marker()
        m.header = header(stamp_ns, frame_id)
        m.ns, m.id, m.action = ns, marker_id, Marker.DELETE
        deletes.append(m)
    return MarkerArray(markers=deletes + [encode_marker(s, stamp_ns, frame_id) for s in markers])
