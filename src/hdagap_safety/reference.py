"""Trajectory-tracking reference control ``u_r`` for the SSA (paper section 6).

The planner hands over a time-parameterised plan; every control step the robot aims for where
the plan says it should be one control step ahead, ``t + dt``. The desired velocity is the plan's
(feed-forward) velocity there plus a correction of the position error that would remain after
the step at that velocity::

    v_des = v_plan(t + dt) + (x_plan(t + dt) - x - v_plan(t + dt) dt) / tau

On a straight segment ``x_plan(t + dt) - v_plan dt = x_plan(t)``, so this is the usual
feed-forward plus proportional tracking law with time constant ``tau``, and ``tau = dt`` is
dead-beat. ``v_des`` is scaled down (direction kept) to the model's speed limit, then turned into
a control:

* holonomic: ``u = (v_des - v) / dt``, both in ``base_link``;
* unicycle: heading error ``alpha`` to ``v_des``, ``omega = alpha / tau_heading`` and forward
  speed ``|v_des| max(cos alpha, 0)``, so the robot turns (almost) in place when the plan lies
  to its side or behind it, and never asks for reverse (a robot that can reverse uses it only
  to escape, :mod:`hdagap_safety.escape`).

The result is clipped to the model's admissible control box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hdagap_msgs_py.kinematics import HolonomicModel, RobotModel, UnicycleModel, rotation_matrix
from hdagap_msgs_py.types import FloatArray, Plan, RobotState
from hdagap_msgs_py.validation import NON_NEGATIVE, POSITIVE, require

_PLAN_INDEX_TOL = 1e-9
"""Times this close (in plan steps) to a plan's start or end count as on it: ``t / dt`` rounds."""


@dataclass(frozen=True)
class ReferenceParams:
    """Gains of the tracking reference.

    Attributes:
        position_time_constant_s: ``tau``, how fast a position error is corrected (>= dt makes
            sense; ``dt`` is dead-beat).
        heading_time_constant_s: ``tau_heading`` of the unicycle's heading control.
        min_heading_speed_mps: below this desired speed the unicycle does not steer, because the
            direction of a (near) zero velocity is noise.
    """

    position_time_constant_s: float = 0.3
    heading_time_constant_s: float = 0.2
    min_heading_speed_mps: float = 1e-4

    def __post_init__(self) -> None:
        require(
            self,
            "reference",
            position_time_constant_s=POSITIVE,
            heading_time_constant_s=POSITIVE,
            min_heading_speed_mps=NON_NEGATIVE,
        )


def sample_plan(plan: Plan, t_s: float) -> tuple[FloatArray, FloatArray]:
    """Position and velocity the plan prescribes at time ``t_s``.

    Positions are linearly interpolated between waypoints; before the plan's start the first
    waypoint and after its end the last waypoint are held, with zero velocity.

    Args:
        plan: the plan (at least one waypoint).
        t_s: query time, s (same clock as ``plan.stamp_s``).

    Returns:
        ``(position (2,), velocity (2,))`` in m and m/s.
    """
    positions = plan.positions_m
    n_segments = len(positions) - 1
    s = (t_s - plan.stamp_s) / plan.dt_s
    if n_segments == 0 or s > n_segments + _PLAN_INDEX_TOL:
        return positions[-1].copy(), np.zeros(2)
    if s < -_PLAN_INDEX_TOL:
        return positions[0].copy(), np.zeros(2)
    # At a waypoint the velocity is that of the segment leaving it, except at the final waypoint,
    # which the robot should still reach at speed rather than already braking for it.
    i = min(max(int(s), 0), n_segments - 1)
    frac = min(max(s - i, 0.0), 1.0)
    velocity = (positions[i + 1] - positions[i]) / plan.dt_s
    return positions[i] + frac * (positions[i + 1] - positions[i]), velocity


def _plan_samples(plan: Plan, times_s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """:func:`sample_plan` at many times at once: positions and velocities, each (T, 2)."""
    positions = plan.positions_m
    n_segments = len(positions) - 1
    s = (np.asarray(times_s, dtype=float) - plan.stamp_s) / plan.dt_s
    if n_segments == 0:
        return np.broadcast_to(positions[-1], (len(s), 2)).copy(), np.zeros((len(s), 2))
    i = np.clip(s.astype(int), 0, n_segments - 1)
    frac = np.clip(s - i, 0.0, 1.0)[:, None]
    segment = positions[i + 1] - positions[i]
    points = positions[i] + frac * segment
    velocity = segment / plan.dt_s
    after = s > n_segments + _PLAN_INDEX_TOL
    before = s < -_PLAN_INDEX_TOL
    points[after], points[before] = positions[-1], positions[0]
    velocity[after | before] = 0.0
    return points, velocity


def plan_positions(plan: Plan, times_s: FloatArray) -> FloatArray:
    """Positions the plan prescribes at many times at once, shape (T, 2), m: linear between
    waypoints, the first one held before the plan's start and the last one after its end (as
    :func:`sample_plan`)."""
    steps = (np.asarray(times_s, dtype=float) - plan.stamp_s) / plan.dt_s
    index = np.arange(len(plan.positions_m))
    return np.column_stack([np.interp(steps, index, plan.positions_m[:, k]) for k in range(2)])


class ReferenceController:
    """Computes the tracking control ``u_r`` that the SSA then filters."""

    def __init__(self, model: RobotModel, params: ReferenceParams | None = None) -> None:
        """Set up the controller.

        Args:
            model: robot model (unicycle or holonomic) whose controls are produced.
            params: gains; defaults if omitted.

        Raises:
            TypeError: for a robot model this controller does not know how to steer.
        """
        if not isinstance(model, UnicycleModel | HolonomicModel):
            raise TypeError(f"no reference control for robot model {model.name!r}")
        self.model = model
        self.params = params or ReferenceParams()

    def control(self, state: RobotState, plan: Plan | None, t_s: float, dt_s: float) -> FloatArray:
        """Reference control toward the plan's position at ``t_s + dt_s``.

        Args:
            state: current robot state.
            plan: the plan to follow; ``None`` (or no waypoints) brakes to a stop.
            t_s: current time, s (the plan's clock).
            dt_s: control period, s.

        Returns:
            ``u_r``, shape (2,), inside ``model.control_bounds(state, dt_s)``.
        """
        if plan is None or len(plan.positions_m) == 0:
            return self.brake(state, dt_s)
        x_plan, v_plan = sample_plan(plan, t_s + dt_s)
        tau = self.params.position_time_constant_s
        v_des = v_plan + (x_plan - state.position - v_plan * dt_s) / tau
        return self.track_velocity(state, v_des, dt_s)

    def rollout(
        self, state: RobotState, plan: Plan | None, t_s: float, dt_s: float, steps: int
    ) -> FloatArray:
        """Where the robot drives in the next ``steps`` control steps if it follows ``plan``
        with this controller (no SSA): positions at ``t_s + k dt_s``, ``k = 0..steps``, shape
        ``(steps + 1, 2)``, m.

        A plan is a path through time, not a path the robot can drive: it may turn more sharply
        than the yaw-rate limit allows or ask for a speed the robot reaches only later, and then
        the robot cuts the corner. This is the path it takes instead. For the unicycle it is the
        same computation as :meth:`control` and the model's step, in scalars: about a tenth of
        the cost of calling them (a 2 s rollout, 20 steps, takes a few tenths of a millisecond).
        """
        if not isinstance(self.model, UnicycleModel) or plan is None or len(plan.positions_m) == 0:
            return self._rollout_generic(state, plan, t_s, dt_s, steps)
        targets, velocities = _plan_samples(plan, t_s + dt_s * np.arange(1, steps + 1, dtype=float))
        samples = zip(targets.tolist(), velocities.tolist(), strict=True)
        lim = self.model.limits
        v_min, v_max, a_max = lim.v_min_mps, lim.v_max_mps, lim.accel_max_mps2
        w_max, reverses = lim.yaw_rate_max_radps, lim.reverses
        tau, tau_h = self.params.position_time_constant_s, self.params.heading_time_constant_s
        min_speed = self.params.min_heading_speed_mps
        x, y, yaw, vx, vy = state.x_m, state.y_m, state.yaw_rad, state.vx_mps, state.vy_mps
        path = [(x, y)]
        for (px, py), (pvx, pvy) in samples:
            c, s = math.cos(yaw), math.sin(yaw)
            along = vx * c + vy * s
            v = along if reverses else math.hypot(vx, vy)
            # ReferenceController.control and track_velocity:
            dx = pvx + (px - x - pvx * dt_s) / tau
            dy = pvy + (py - y - pvy * dt_s) / tau
            speed_des = min(math.hypot(dx, dy), v_max)
            if speed_des < min_speed:
                omega = forward = 0.0
            else:
                err = math.atan2(dy, dx) - yaw
                err = math.atan2(math.sin(err), math.cos(err))
                omega = err / tau_h
                forward = speed_des * max(math.cos(err), 0.0)
            a_lo = max(-a_max, (v_min - v) / dt_s)
            a_hi = max(min(a_max, (v_max - v) / dt_s), a_lo)
            accel = min(max((forward - v) / dt_s, a_lo), a_hi)
            omega = min(max(omega, -w_max), w_max)
            # UnicycleModel.command_from_control and step:
            dv = min(max(v + accel * dt_s - along, -a_max * dt_s), a_max * dt_s)
            speed = min(max(along + dv, v_min), v_max)
            yaw = math.atan2(math.sin(yaw + omega * dt_s), math.cos(yaw + omega * dt_s))
            vx, vy = speed * math.cos(yaw), speed * math.sin(yaw)
            x, y = x + vx * dt_s, y + vy * dt_s
            path.append((x, y))
        return np.array(path)

    def heading_rollouts(
        self, state: RobotState, headings_rad: FloatArray, dt_s: float, steps: int
    ) -> FloatArray:
        """Where a unicycle drives in ``steps`` control steps steering toward full speed along
        each heading (:meth:`track_velocity`, as the escape's reference does), shape
        ``(headings, steps + 1, 2)``, m: turning while it slows down, then speeding up.

        Raises:
            TypeError: for a robot model that is not a unicycle.
        """
        if not isinstance(self.model, UnicycleModel):
            raise TypeError(f"heading rollouts are for the unicycle, not {self.model.name!r}")
        lim = self.model.limits
        tau_h, dt = self.params.heading_time_constant_s, dt_s
        headings = np.asarray(headings_rad, dtype=float)
        n = len(headings)
        x, y = np.full(n, state.x_m), np.full(n, state.y_m)
        yaw, vx, vy = np.full(n, state.yaw_rad), np.full(n, state.vx_mps), np.full(n, state.vy_mps)
        steer = lim.v_max_mps >= self.params.min_heading_speed_mps
        paths = np.empty((n, steps + 1, 2))
        paths[:, 0, 0], paths[:, 0, 1] = x, y
        for k in range(steps):
            c, s = np.cos(yaw), np.sin(yaw)
            along = vx * c + vy * s
            v = along if lim.reverses else np.hypot(vx, vy)
            if steer:
                err = headings - yaw
                err = np.arctan2(np.sin(err), np.cos(err))
                omega = err / tau_h
                forward = lim.v_max_mps * np.maximum(np.cos(err), 0.0)
            else:
                omega = forward = np.zeros(n)
            a_lo = np.maximum(-lim.accel_max_mps2, (lim.v_min_mps - v) / dt)
            a_hi = np.maximum(np.minimum(lim.accel_max_mps2, (lim.v_max_mps - v) / dt), a_lo)
            accel = np.minimum(np.maximum((forward - v) / dt, a_lo), a_hi)
            omega = np.clip(omega, -lim.yaw_rate_max_radps, lim.yaw_rate_max_radps)
            dv = np.clip(v + accel * dt - along, -lim.accel_max_mps2 * dt, lim.accel_max_mps2 * dt)
            speed = np.clip(along + dv, lim.v_min_mps, lim.v_max_mps)
            yaw = np.arctan2(np.sin(yaw + omega * dt), np.cos(yaw + omega * dt))
            vx, vy = speed * np.cos(yaw), speed * np.sin(yaw)
            x, y = x + vx * dt, y + vy * dt
            paths[:, k + 1, 0], paths[:, k + 1, 1] = x, y
        return paths

    def _rollout_generic(
        self, state: RobotState, plan: Plan | None, t_s: float, dt_s: float, steps: int
    ) -> FloatArray:
        path = np.empty((steps + 1, 2))
        path[0] = state.position
        for k in range(steps):
            u = self.control(state, plan, t_s + k * dt_s, dt_s)
            state = self.model.step(state, self.model.command_from_control(state, u, dt_s), dt_s)
            path[k + 1] = state.position
        return path

    def brake(self, state: RobotState, dt_s: float) -> FloatArray:
        """Control that decelerates toward rest as fast as the limits allow, without steering."""
        return self.track_velocity(state, np.zeros(2), dt_s)

    def track_velocity(self, state: RobotState, v_des: FloatArray, dt_s: float) -> FloatArray:
        """Control that steers toward the velocity ``v_des`` (m/s), inside the control box."""
        lo, hi = self.model.control_bounds(state, dt_s)
        v_max = self.model.limits.v_max_mps
        if isinstance(self.model, HolonomicModel):
            # Per-axis speed limit of base_link: scale the whole vector so the direction is kept.
            v_body = rotation_matrix(state.yaw_rad).T @ v_des
            peak = float(np.max(np.abs(v_body)))
            if peak > v_max:
                v_body = v_body * (v_max / peak)
            u = (v_body - np.array(state.body_velocity())) / dt_s
        else:
            speed_des = min(float(np.hypot(v_des[0], v_des[1])), v_max)
            if speed_des < self.params.min_heading_speed_mps:
                omega, forward = 0.0, 0.0
            else:
                heading_error = math.atan2(v_des[1], v_des[0]) - state.yaw_rad
                heading_error = math.atan2(math.sin(heading_error), math.cos(heading_error))
                omega = heading_error / self.params.heading_time_constant_s
                forward = speed_des * max(math.cos(heading_error), 0.0)
            u = np.array([(forward - self.model.forward_speed_mps(state)) / dt_s, omega])
        return np.minimum(np.maximum(u, lo), hi)
