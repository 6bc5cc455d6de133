"""Escape heading: where to go when the SSA cannot keep every safety index from growing.

The SSA looks one derivative ahead. When it is infeasible — agents converging from several
sides, or one that is faster than the robot closing from behind — the control it returns
minimises the instantaneous violation, and for a unicycle that is often "stand still": at rest a
yaw rate does not change any distance's derivative, so the filter sees no value in turning. The
robot then waits to be hit. What it needs is a direction to leave in, judged over seconds, not
over one step.

:func:`escape_velocity` scores a fan of headings by the closest predicted approach to the tracked
agents (constant velocity, as the Kalman model predicts them) over ``horizon_s`` if the robot
turned to that heading at its yaw-rate limit and then drove at full speed, and returns the full-
speed velocity along the best one. Headings whose clearance reaches ``clear_m`` count as equally
good, and among those the one nearest the preferred direction (the plan's) wins, so the robot
leaves the trap toward where it was going. During an escape the previous step's heading is kept
unless another's capped clearance is larger by ``switch_fraction * clear_m``: headings of about
equal clearance on opposite sides otherwise alternate from step to step, and a unicycle that
turns back and forth leaves in neither direction. The safety controller uses it as the SSA's
reference on infeasible steps only: the SSA still filters it, and among the controls of least
violation it returns the one nearest this reference (see :mod:`hdagap_safety.qp2d`), so the
robot turns and drives out where the filter allows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdagap_msgs_py.types import FloatArray, RobotState
from hdagap_msgs_py.validation import NON_NEGATIVE, POSITIVE, at_least, require


@dataclass(frozen=True)
class EscapeParams:
    """Parameters of the escape heading.

    Attributes:
        enabled: use the escape reference on infeasible SSA steps.
        horizon_s: how far ahead clearances are predicted, s.
        n_headings: headings scored, evenly spaced over the full circle.
        n_samples: time samples over the horizon.
        clear_m: a predicted clearance (centre distance) at least this large counts as escaped;
            among such headings the one nearest the preferred direction is taken.
        switch_fraction: while escaping, the previous heading is kept unless another one's
            clearance (capped at ``clear_m``) is larger by this fraction of ``clear_m``.
    """

    enabled: bool = True
    horizon_s: float = 4.0
    n_headings: int = 36
    n_samples: int = 20
    clear_m: float = 0.1
    switch_fraction: float = 0.1

    def __post_init__(self) -> None:
        require(
            self,
            "SSA escape",
            horizon_s=POSITIVE,
            n_headings=at_least(4),
            n_samples=at_least(2),
            clear_m=POSITIVE,
            switch_fraction=NON_NEGATIVE,
        )


def predicted_clearance(
    state: RobotState,
    headings_rad: FloatArray,
    agents_xy: FloatArray,
    agents_vel: FloatArray,
    *,
    v_max_mps: float,
    turn_rate_radps: float,
    horizon_s: float,
    n_samples: int,
) -> FloatArray:
    """Closest predicted robot-agent centre distance for each heading, m.

    The robot turns from its yaw to the heading at ``turn_rate_radps`` (``inf`` for a holonomic
    robot: no turn needed), keeping its current velocity meanwhile, then drives at ``v_max_mps``
    along the heading; agents keep their velocities.

    Args:
        state: robot state.
        headings_rad: candidate headings, shape (h,), rad in ``odom``.
        agents_xy: agent centres, shape (m, 2), m.
        agents_vel: agent velocities, shape (m, 2), m/s.
        v_max_mps: robot speed limit, m/s.
        turn_rate_radps: yaw-rate limit, rad/s.
        horizon_s: prediction horizon, s.
        n_samples: time samples in ``[0, horizon_s]``.

    Returns:
        Shape (h,); ``inf`` with no agents.
    """
    headings = np.asarray(headings_rad, dtype=float)
    if len(agents_xy) == 0:
        return np.full(len(headings), np.inf)
    t = np.linspace(0.0, horizon_s, n_samples)
    turn = np.abs(np.angle(np.exp(1j * (headings - state.yaw_rad))))
    turn_s = turn / turn_rate_radps if np.isfinite(turn_rate_radps) else np.zeros_like(turn)
    coast_s = np.minimum(t[None, :], turn_s[:, None])
    drive_s = np.maximum(t[None, :] - turn_s[:, None], 0.0)
    direction = np.column_stack([np.cos(headings), np.sin(headings)])
    robot = (
        state.position
        + coast_s[..., None] * state.velocity
        + drive_s[..., None] * v_max_mps * direction[:, None, :]
    )  # (h, T, 2)
    agents = np.asarray(agents_xy)[None, :, :] + t[:, None, None] * np.asarray(agents_vel)[None]
    gaps = np.linalg.norm(robot[:, :, None, :] - agents[None, :, :, :], axis=-1)  # (h, T, m)
    return gaps.min(axis=(1, 2))


def escape_velocity(
    state: RobotState,
    agents_xy: FloatArray,
    agents_vel: FloatArray,
    preferred_dir: FloatArray | None,
    params: EscapeParams,
    *,
    v_max_mps: float,
    turn_rate_radps: float,
    previous_heading_rad: float | None = None,
) -> tuple[FloatArray, float]:
    """Full-speed velocity along the best escape heading, and its predicted clearance.

    Args:
        state: robot state.
        agents_xy: tracked agent centres, shape (m, 2), m.
        agents_vel: their velocities, shape (m, 2), m/s.
        preferred_dir: direction to prefer among escaped headings (e.g. the plan's velocity);
            ``None`` or zero prefers the current heading.
        params: escape parameters.
        v_max_mps: robot speed limit, m/s.
        turn_rate_radps: yaw-rate limit, rad/s (``inf`` for a holonomic robot).
        previous_heading_rad: the heading chosen at the previous step of this escape, if any.

    Returns:
        ``(v_des (2,), clearance_m)``.
    """
    headings = np.linspace(-np.pi, np.pi, params.n_headings, endpoint=False)
    clearance = predicted_clearance(
        state,
        headings,
        agents_xy,
        agents_vel,
        v_max_mps=v_max_mps,
        turn_rate_radps=turn_rate_radps,
        horizon_s=params.horizon_s,
        n_samples=params.n_samples,
    )
    if preferred_dir is not None and float(np.hypot(*preferred_dir)) > 0:
        preferred = float(np.arctan2(preferred_dir[1], preferred_dir[0]))
    else:
        preferred = state.yaw_rad
    off = np.abs(np.angle(np.exp(1j * (headings - preferred))))
    capped = np.minimum(clearance, params.clear_m)
    # Lexicographic: capped clearance first, then closeness to the preferred direction.
    best = int(np.lexsort((off, -capped))[0])
    if previous_heading_rad is not None:
        kept = int(np.argmin(np.abs(np.angle(np.exp(1j * (headings - previous_heading_rad))))))
        if capped[kept] + params.switch_fraction * params.clear_m >= capped[best]:
            best = kept
    heading = headings[best]
    return v_max_mps * np.array([np.cos(heading), np.sin(heading)]), float(clearance[best])
