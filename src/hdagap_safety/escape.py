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
reference on infeasible steps: the SSA still filters it, and among the controls of least
violation it returns the one nearest this reference (see :mod:`hdagap_safety.qp2d`), so the
robot turns and drives out where the filter allows.

**Anticipation** (``anticipation_s > 0``; off in the paper's profile). The SSA's index looks one
derivative ahead, which is enough when agents are as slow as the robot. A robot that needs a
second to reach full speed or to stop, among people faster than it, is trapped long before the
index becomes active. With anticipation the controller also escapes whenever the plan itself,
as the robot will drive it (:meth:`~hdagap_safety.reference.ReferenceController.rollout`: the
tracking controller and the robot's limits, which cut the corners of a plan that turns faster
than the robot can; ``anticipation_path``), is predicted to come within ``clear_m`` of a tracked
agent within ``anticipation_s`` (:func:`path_clearance`; after its last waypoint the plan holds
still, as the robot would). The escape candidates then follow the robot's dynamics more
closely: after the turn the speed ramps up at the acceleration limit instead of jumping to full
speed, and braking to rest where it is (waiting for the agents to pass) is a candidate too,
preferred over any heading 90 degrees or more off the plan's direction (``brake_candidate``
scores it without anticipation too); so is backing away along
the heading (braking, then reversing at the robot's reverse speed limit) for a robot that can
reverse (``v_min_mps < 0``), ranked just after braking. The previous heading is kept only
between two steps that both chose a heading. With ``anticipation_path`` ``"rollout"`` the
safety controller scores each heading on the path its unicycle drives toward it
(``heading_paths``: the tracking law slows the robot while it turns, where the model above
coasts at its speed), as it judges the plan on the path the robot drives. A prediction's error
grows with how far ahead it looks (people change pace and direction), so with
``clearance_growth_mps`` a pass predicted ``t`` seconds ahead needs that much more clearance per
second, in the plan check and for every candidate.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from hdagap_msgs_py.types import FloatArray, RobotState
from hdagap_msgs_py.validation import NON_NEGATIVE, POSITIVE, at_least, one_of, require

ANTICIPATION_PATHS = ("rollout", "plan")
"""Values of :attr:`EscapeParams.anticipation_path`."""


@dataclass(frozen=True)
class EscapeParams:
    """Parameters of the escape heading.

    Attributes:
        enabled: use the escape reference on infeasible SSA steps.
        horizon_s: how far ahead clearances are predicted, s. At the paper's scale agents
            close in on a robot driving away from them at as little as a centimetre per second:
            one 0.13 m away reaches it about 7 s later, while over 4 s it still looks 0.07 m
            off. 8 s covers such approaches (paper-50 episodes 50 and 56 of ``--seed 0``).
        n_headings: headings scored, evenly spaced over the full circle.
        n_samples: time samples over the horizon.
        clear_m: a predicted clearance (centre distance) at least this large counts as escaped;
            among such headings the one nearest the preferred direction is taken.
        switch_fraction: while escaping, the previous heading is kept unless another one's
            clearance (capped at ``clear_m``) is larger by this fraction of ``clear_m``.
        anticipation_s: with ``> 0``, also escape while the plan is predicted to come within
            ``clear_m`` of an agent within this many seconds, and score the candidates with the
            acceleration limit and a braking candidate (see the module docstring); ``0``
            escapes on infeasible SSA steps only.
        anticipation_path: which robot paths anticipation predicts: ``"rollout"``, where the
            robot drives with its tracking controller and its limits, following the plan (a
            unicycle cuts the corners of a plan that turns faster than it can) and toward each
            escape heading (it slows while it turns); or ``"plan"``, the plan's own positions
            shifted to start where the robot is, and the turn-then-drive escape model.
        clearance_growth_mps: with anticipation, a predicted distance ``t`` seconds ahead
            counts as this much per second less (for the plan check and every candidate): a
            constant-velocity prediction's error grows with its horizon.
        brake_candidate: score braking to rest beside the headings on every escape, ranked as
            with anticipation (which always scores it): an agent crossing ahead passes a robot
            that waits, where every full-speed heading may meet another agent of a pincer. Off
            in the paper's profile: on paper-100 seeds 17-19 it changed 10 of 300 episodes,
            5 each way (docs/experiments.md).
    """

    enabled: bool = True
    horizon_s: float = 8.0
    n_headings: int = 36
    n_samples: int = 20
    clear_m: float = 0.1
    switch_fraction: float = 0.1
    anticipation_s: float = 0.0
    anticipation_path: str = "rollout"
    clearance_growth_mps: float = 0.0
    brake_candidate: bool = False

    def __post_init__(self) -> None:
        require(
            self,
            "SSA escape",
            horizon_s=POSITIVE,
            n_headings=at_least(4),
            n_samples=at_least(2),
            clear_m=POSITIVE,
            switch_fraction=NON_NEGATIVE,
            anticipation_s=NON_NEGATIVE,
            anticipation_path=one_of(*ANTICIPATION_PATHS),
            clearance_growth_mps=NON_NEGATIVE,
        )

    @property
    def anticipates(self) -> bool:
        return self.enabled and self.anticipation_s > 0


def path_clearance(
    path_xy: FloatArray,
    times_s: FloatArray,
    agents_xy: FloatArray,
    agents_vel: FloatArray,
    growth_mps: float = 0.0,
) -> float:
    """Closest centre distance between a timed robot path and agents at constant velocity, m.

    Args:
        path_xy: robot positions, shape (T, 2), m.
        times_s: their times from now, shape (T,), s.
        agents_xy: agent centres now, shape (m, 2), m.
        agents_vel: agent velocities, shape (m, 2), m/s.
        growth_mps: each distance is reduced by this much per second of prediction before the
            minimum is taken: the clearance a path needs grows with how far ahead it is
            predicted (see :attr:`EscapeParams.clearance_growth_mps`).

    Returns:
        The smallest distance over the samples; ``inf`` with no agents.
    """
    return float(
        paths_clearance(np.asarray(path_xy)[None], times_s, agents_xy, agents_vel, growth_mps)[0]
    )


def paths_clearance(
    paths_xy: FloatArray,
    times_s: FloatArray,
    agents_xy: FloatArray,
    agents_vel: FloatArray,
    growth_mps: float = 0.0,
) -> FloatArray:
    """:func:`path_clearance` of many timed paths at once: shape (h, T, 2) -> (h,), m."""
    if len(agents_xy) == 0:
        return np.full(len(paths_xy), np.inf)
    times = np.asarray(times_s)[:, None, None]
    agents = np.asarray(agents_xy)[None] + times * np.asarray(agents_vel)
    gaps = np.linalg.norm(np.asarray(paths_xy)[:, :, None, :] - agents[None], axis=-1)
    if growth_mps:
        gaps = gaps - growth_mps * times[..., 0]
    return gaps.min(axis=(1, 2))


def _ramp_distance(
    t_s: FloatArray, v0_mps: float, v_max_mps: float, accel_mps2: float
) -> FloatArray:
    """Distance covered in ``t_s`` starting at ``v0_mps`` and accelerating at ``accel_mps2`` up
    to ``v_max_mps`` (``accel_mps2 = inf``: at ``v_max_mps`` throughout)."""
    if math.isinf(accel_mps2):
        return v_max_mps * t_s
    ramp_s = max(v_max_mps - v0_mps, 0.0) / accel_mps2
    t_ramp = np.minimum(t_s, ramp_s)
    return v0_mps * t_ramp + 0.5 * accel_mps2 * t_ramp**2 + v_max_mps * (t_s - t_ramp)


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
    accel_mps2: float = math.inf,
    growth_mps: float = 0.0,
) -> FloatArray:
    """Closest predicted robot-agent centre distance for each heading, m.

    The robot turns from its yaw to the heading at ``turn_rate_radps`` (``inf`` for a holonomic
    robot: no turn needed), keeping its current velocity meanwhile, then drives along the
    heading, from its current speed up to ``v_max_mps`` at ``accel_mps2`` (``inf``: at
    ``v_max_mps`` at once); agents keep their velocities.

    Args:
        state: robot state.
        headings_rad: candidate headings, shape (h,), rad in ``odom``.
        agents_xy: agent centres, shape (m, 2), m.
        agents_vel: agent velocities, shape (m, 2), m/s.
        v_max_mps: robot speed limit, m/s.
        turn_rate_radps: yaw-rate limit, rad/s.
        horizon_s: prediction horizon, s.
        n_samples: time samples in ``[0, horizon_s]``.
        accel_mps2: acceleration limit, m/s^2.
        growth_mps: clearance growth per second ahead (:func:`path_clearance`).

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
    drive_m = _ramp_distance(drive_s, state.speed_mps, v_max_mps, accel_mps2)
    direction = np.column_stack([np.cos(headings), np.sin(headings)])
    robot = (
        state.position
        + coast_s[..., None] * state.velocity
        + drive_m[..., None] * direction[:, None, :]
    )  # (h, T, 2)
    return paths_clearance(robot, t, agents_xy, agents_vel, growth_mps)


def braking_clearance(
    state: RobotState,
    agents_xy: FloatArray,
    agents_vel: FloatArray,
    *,
    accel_mps2: float,
    horizon_s: float,
    n_samples: int,
    growth_mps: float = 0.0,
) -> float:
    """Closest predicted centre distance if the robot brakes at ``accel_mps2`` along its
    velocity and then stays at rest, m (``inf`` with no agents; ``growth_mps`` as in
    :func:`path_clearance`)."""
    t = np.linspace(0.0, horizon_s, n_samples)
    speed = state.speed_mps
    t_stop = np.minimum(t, speed / accel_mps2)
    travelled = speed * t_stop - 0.5 * accel_mps2 * t_stop**2
    direction = state.velocity / speed if speed > 0 else np.zeros(2)
    path = state.position + travelled[:, None] * direction
    return path_clearance(path, t, agents_xy, agents_vel, growth_mps)


STOP_OFFSET_RAD = 0.5 * math.pi
"""With anticipation, braking to rest counts as this far off the preferred direction: waiting
for the agents to pass beats turning away from the plan by a right angle or more."""


def reversing_clearance(
    state: RobotState,
    agents_xy: FloatArray,
    agents_vel: FloatArray,
    *,
    v_min_mps: float,
    accel_mps2: float,
    horizon_s: float,
    n_samples: int,
    growth_mps: float = 0.0,
) -> float:
    """Closest predicted centre distance if the robot, without turning, brakes at
    ``accel_mps2`` and then drives backwards at ``-v_min_mps``, m (``inf`` with no agents;
    ``growth_mps`` as in :func:`path_clearance`)."""
    t = np.linspace(0.0, horizon_s, n_samples)
    heading = np.array([np.cos(state.yaw_rad), np.sin(state.yaw_rad)])
    v0 = float(np.dot(state.velocity, heading))
    t_ramp = np.minimum(t, max(v0 - v_min_mps, 0.0) / accel_mps2)
    travelled = v0 * t_ramp - 0.5 * accel_mps2 * t_ramp**2 + v_min_mps * (t - t_ramp)
    path = state.position + travelled[:, None] * heading
    return path_clearance(path, t, agents_xy, agents_vel, growth_mps)


class Escape(NamedTuple):
    """The chosen escape.

    Attributes:
        velocity: velocity to steer toward, m/s (zero: brake to rest).
        clearance_m: its predicted clearance, m.
        reverse: back away along the heading instead (``velocity`` then points backwards).
    """

    velocity: FloatArray
    clearance_m: float
    reverse: bool = False


def escape_velocity(
    state: RobotState,
    agents_xy: FloatArray,
    agents_vel: FloatArray,
    preferred_dir: FloatArray | None,
    params: EscapeParams,
    *,
    v_max_mps: float,
    turn_rate_radps: float,
    accel_mps2: float = math.inf,
    v_min_mps: float = 0.0,
    previous_heading_rad: float | None = None,
    heading_paths: Callable[[FloatArray], tuple[FloatArray, FloatArray]] | None = None,
) -> Escape:
    """Velocity toward the best escape, and its predicted clearance.

    Args:
        state: robot state.
        agents_xy: tracked agent centres, shape (m, 2), m.
        agents_vel: their velocities, shape (m, 2), m/s.
        preferred_dir: direction to prefer among escaped headings (e.g. the plan's velocity);
            ``None`` or zero prefers the current heading.
        params: escape parameters.
        v_max_mps: robot speed limit, m/s.
        turn_rate_radps: yaw-rate limit, rad/s (``inf`` for a holonomic robot).
        accel_mps2: acceleration limit, m/s^2; the headings' ramp with ``params.anticipates``,
            and braking with it or ``params.brake_candidate``.
        v_min_mps: minimum forward speed, m/s; below zero (and with ``params.anticipates``)
            backing away is a candidate.
        previous_heading_rad: the heading chosen at the previous step of this escape, if any
            (``None`` also when the previous step braked or backed away).
        heading_paths: with ``params.anticipates``, the paths the robot drives toward each
            heading, ``headings -> (positions (h, T, 2), times (T,))`` (e.g.
            :meth:`~hdagap_safety.reference.ReferenceController.heading_rollouts`), scored
            instead of the turn-then-drive model of :func:`predicted_clearance`.

    Returns:
        Full speed along the best heading; with ``params.anticipates`` or
        ``params.brake_candidate`` also zero when braking to rest is best; with
        ``params.anticipates`` also backing away at ``-v_min_mps`` (``reverse``).
    """
    anticipates = params.anticipates
    growth = params.clearance_growth_mps if anticipates else 0.0
    reverse_index = -1
    headings = np.linspace(-np.pi, np.pi, params.n_headings, endpoint=False)
    if anticipates and heading_paths is not None:
        clearance = paths_clearance(*heading_paths(headings), agents_xy, agents_vel, growth)
    else:
        clearance = predicted_clearance(
            state,
            headings,
            agents_xy,
            agents_vel,
            v_max_mps=v_max_mps,
            turn_rate_radps=turn_rate_radps,
            horizon_s=params.horizon_s,
            n_samples=params.n_samples,
            accel_mps2=accel_mps2 if anticipates else math.inf,
            growth_mps=growth,
        )
    if preferred_dir is not None and float(np.hypot(*preferred_dir)) > 0:
        preferred = float(np.arctan2(preferred_dir[1], preferred_dir[0]))
    else:
        preferred = state.yaw_rad
    off = np.abs(np.angle(np.exp(1j * (headings - preferred))))
    velocities = v_max_mps * np.column_stack([np.cos(headings), np.sin(headings)])
    first_heading = 0
    if (anticipates or params.brake_candidate) and math.isfinite(accel_mps2):
        stop = braking_clearance(
            state,
            agents_xy,
            agents_vel,
            accel_mps2=accel_mps2,
            horizon_s=params.horizon_s,
            n_samples=params.n_samples,
            growth_mps=growth,
        )
        # First, so that it wins the tie with a heading exactly a right angle off.
        clearance = np.insert(clearance, 0, stop)
        off = np.insert(off, 0, STOP_OFFSET_RAD)
        velocities = np.vstack([np.zeros(2), velocities])
        first_heading = 1
        if anticipates and v_min_mps < 0:
            back = reversing_clearance(
                state,
                agents_xy,
                agents_vel,
                v_min_mps=v_min_mps,
                accel_mps2=accel_mps2,
                horizon_s=params.horizon_s,
                n_samples=params.n_samples,
                growth_mps=growth,
            )
            heading = np.array([np.cos(state.yaw_rad), np.sin(state.yaw_rad)])
            clearance = np.insert(clearance, 1, back)
            off = np.insert(off, 1, STOP_OFFSET_RAD)
            velocities = np.insert(velocities, 1, v_min_mps * heading, axis=0)
            reverse_index = 1
            first_heading = 2
    capped = np.minimum(clearance, params.clear_m)
    # Lexicographic: capped clearance first, then closeness to the preferred direction.
    best = int(np.lexsort((off, -capped))[0])
    if previous_heading_rad is not None:
        kept = first_heading + int(
            np.argmin(np.abs(np.angle(np.exp(1j * (headings - previous_heading_rad)))))
        )
        if capped[kept] + params.switch_fraction * params.clear_m >= capped[best]:
            best = kept
    return Escape(velocities[best].copy(), float(clearance[best]), best == reverse_index)
