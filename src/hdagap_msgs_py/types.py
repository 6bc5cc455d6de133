"""Typed views of the data exchanged between sensing, tracking, planning and safety.

Frames follow REP 103/105: positions and velocities of tracks, plans and odometry are in the
``odom`` frame (x forward/east, y left/north, z up, yaw counter-clockwise from +x); laser angles are
in ``base_scan``, which coincides with ``base_link``. Units are SI throughout (m, s, rad).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
SCAN_FRAME = "base_scan"

TRACK_DTYPE = np.dtype(
    [
        ("id", np.uint32),
        ("x", np.float64),
        ("y", np.float64),
        ("vx", np.float64),
        ("vy", np.float64),
        ("radius", np.float64),
        ("cov", np.float64, (4, 4)),
    ]
)
"""One row per confirmed track: state [x, y, vx, vy] in ``odom`` and its 4x4 covariance."""


GROUND_TRUTH_DTYPE = np.dtype(
    [
        ("id", np.uint32),
        ("x", np.float64),
        ("y", np.float64),
        ("vx", np.float64),
        ("vy", np.float64),
        ("radius", np.float64),
    ]
)
"""True agent states from the simulator, for evaluation and recording only (never planning)."""


def empty_tracks(n: int = 0) -> np.ndarray:
    """Return a zeroed track table with ``n`` rows."""
    return np.zeros(n, dtype=TRACK_DTYPE)


def track_columns(tracks: np.ndarray) -> tuple[FloatArray, FloatArray]:
    """Estimated agent centres and velocities of a track table, each ``(m, 2)`` (one copy of
    the four columns; cheaper than two ``column_stack`` calls)."""
    columns = np.empty((4, len(tracks)))
    for row, name in enumerate(("x", "y", "vx", "vy")):
        columns[row] = tracks[name]
    return columns[:2].T, columns[2:].T


@dataclass(frozen=True)
class LaserScanData:
    """What a ``sensor_msgs/LaserScan`` carries, as numpy.

    ``ranges_m[i]`` is measured along ``angle_min_rad + i * angle_increment_rad`` in ``base_scan``.
    ``inf`` means no return within ``range_max_m``; NaN means an invalid beam.
    """

    stamp_s: float
    angle_min_rad: float
    angle_increment_rad: float
    range_min_m: float
    range_max_m: float
    ranges_m: FloatArray
    frame_id: str = SCAN_FRAME

    @property
    def angles_rad(self) -> FloatArray:
        """Beam angles in ``base_scan``."""
        beams = np.arange(len(self.ranges_m), dtype=float)
        return self.angle_min_rad + self.angle_increment_rad * beams

    @property
    def angle_max_rad(self) -> float:
        """Angle of the last beam (as in ``LaserScan.angle_max``)."""
        return self.angle_min_rad + self.angle_increment_rad * (len(self.ranges_m) - 1)


@dataclass(frozen=True)
class RobotState:
    """Planar robot state in ``odom``: position, heading and world-frame velocity."""

    x_m: float
    y_m: float
    yaw_rad: float
    vx_mps: float
    vy_mps: float
    stamp_s: float = 0.0

    @property
    def position(self) -> FloatArray:
        return np.array([self.x_m, self.y_m])

    @property
    def velocity(self) -> FloatArray:
        return np.array([self.vx_mps, self.vy_mps])

    @functools.cached_property
    def speed_mps(self) -> float:
        # Cached (a state is immutable): a control step asks for it several times.
        return float(np.hypot(self.vx_mps, self.vy_mps))

    def body_velocity(self) -> tuple[float, float]:
        """Velocity in ``base_link`` (what ``Odometry.twist`` carries)."""
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        return (c * self.vx_mps + s * self.vy_mps, -s * self.vx_mps + c * self.vy_mps)


@dataclass(frozen=True)
class VelocityCommand:
    """What a ``geometry_msgs/Twist`` on ``/cmd_vel`` carries, in ``base_link``."""

    linear_x_mps: float = 0.0
    linear_y_mps: float = 0.0
    angular_z_radps: float = 0.0


STOP = VelocityCommand()


@dataclass(frozen=True)
class Plan:
    """A time-parameterised path: ``positions_m[i]`` is where to be at ``stamp_s + i * dt_s``.

    ``positions_m[0]`` is the robot position the plan was computed from.
    """

    stamp_s: float
    dt_s: float
    positions_m: FloatArray

    @property
    def horizon_steps(self) -> int:
        return len(self.positions_m) - 1


@dataclass(frozen=True)
class SafeDistances:
    """Robust safe distances per track per horizon step (paper algorithm 2).

    ``d_safe_m[j, i]`` is the distance the robot point must keep from track ``track_ids[j]``'s
    predicted centre at step ``i`` (``i = 0..N``). ``replan_step`` is the first step at which some
    track's safe distance reaches the upper bound (``N`` if none does).
    """

    stamp_s: float
    dt_s: float
    track_ids: npt.NDArray[np.uint32]
    d_safe_m: FloatArray
    replan_step: int

    @staticmethod
    def empty(stamp_s: float, dt_s: float, horizon_steps: int) -> SafeDistances:
        return SafeDistances(
            stamp_s,
            dt_s,
            np.zeros(0, dtype=np.uint32),
            np.zeros((0, horizon_steps + 1)),
            horizon_steps,
        )


@dataclass
class Counters:
    """Event counters that must stay visible (fallbacks, infeasible solves, resets)."""

    values: dict[str, int] = field(default_factory=dict)

    def incr(self, name: str, by: int = 1) -> None:
        self.values[name] = self.values.get(name, 0) + by
