"""The high-rate control loop of the paper's section 7: tracking reference, then SSA filter.

Each step: ``u_r`` from :class:`~hdagap_safety.reference.ReferenceController` (a brake when there
is no plan or the goal is reached), filtered by :class:`~hdagap_safety.ssa.SSAFilter` against the
tracked agents, and sent as the velocity it produces after one control step. The SSA sees the
tracker's estimates only, never ground truth (the authors' code did; see PAPER.md), and it still
filters the goal-stop brake: a stopped robot may have to move out of an agent's way.

When the SSA is infeasible, the step is filtered again with the reference toward the escape
heading of :mod:`hdagap_safety.escape` (the plan's direction preferred), so that among the
controls of least violation the robot gets the one that turns and drives out of the trap; it
keeps that reference until no safety index is active any more. With the escape's anticipation
(``ssa.escape.anticipation_s > 0``) it also escapes, and keeps escaping, while following the
plan would bring the robot within ``ssa.escape.clear_m`` of a tracked agent within that time:
judged on the path the robot drives, rolled out through the tracking controller and its limits
(:meth:`~hdagap_safety.reference.ReferenceController.rollout`), not on the plan's waypoints,
which a unicycle cannot follow round a sharp turn; and the escape headings are scored on the
paths it drives toward them (:meth:`~hdagap_safety.reference.ReferenceController.heading_rollouts`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from hdagap_msgs_py.kinematics import HolonomicModel, RobotModel, UnicycleModel
from hdagap_msgs_py.types import Counters, Plan, RobotState, VelocityCommand, track_columns
from hdagap_safety.escape import escape_velocity, path_clearance
from hdagap_safety.reference import (
    ReferenceController,
    ReferenceParams,
    plan_positions,
    sample_plan,
)
from hdagap_safety.ssa import SSAFilter, SSAInfo, SSAParams, finite_agents

COUNTER_NAMES = ("steps", "modified", "infeasible", "escape", "no_plan", "goal_stop")
"""Counters kept by :class:`SafetyController` (all present from the start, at 0; also
``ignored_tracks`` once a track is ignored)."""


class SafetyController:
    """Reference tracking plus SSA, one call per control step.

    Attributes:
        goal_xy: goal position in ``odom`` (m) or ``None``; within ``goal_tolerance_m`` of it the
            reference brakes. May be reassigned when a new goal arrives.
        goal_tolerance_m: radius of the goal stop, m.
        counters: ``steps``, ``modified`` (SSA changed the control), ``infeasible`` (no control
            met every safety constraint), ``escape`` (steps steered toward the escape heading),
            ``no_plan`` (braked for lack of a plan), ``goal_stop``, ``ignored_tracks`` (tracks
            with a non-finite position or velocity, left out).
    """

    def __init__(
        self,
        model: RobotModel,
        reference_params: ReferenceParams | None = None,
        ssa_params: SSAParams | None = None,
        goal_xy: tuple[float, float] | None = None,
        goal_tolerance_m: float = 0.05,
    ) -> None:
        """Set up the loop.

        Args:
            model: robot model shared by the reference, the SSA and the command conversion.
            reference_params: tracking gains; defaults if omitted.
            ssa_params: SSA parameters; the paper's values if omitted.
            goal_xy: optional goal position, m.
            goal_tolerance_m: goal-stop radius, m.
        """
        if goal_tolerance_m < 0:
            raise ValueError(f"goal_tolerance_m must be >= 0, got {goal_tolerance_m}")
        self.model = model
        self.reference = ReferenceController(model, reference_params)
        self.ssa = SSAFilter(model, ssa_params)
        self.goal_xy = goal_xy
        self.goal_tolerance_m = goal_tolerance_m
        self.counters = Counters({name: 0 for name in COUNTER_NAMES})
        self._escaping = False
        self._escape_heading: float | None = None

    @property
    def escaping(self) -> bool:
        """Whether an escape (toward the escape heading) is in progress."""
        return self._escaping

    def reset(self) -> None:
        """Forget the escape in progress (the clock jumped back: it belongs to another
        timeline)."""
        self._escaping = False
        self._escape_heading = None

    def at_goal(self, state: RobotState) -> bool:
        """Whether the robot is within the goal tolerance (never without a goal)."""
        if self.goal_xy is None:
            return False
        return bool(
            np.hypot(state.x_m - self.goal_xy[0], state.y_m - self.goal_xy[1])
            <= self.goal_tolerance_m
        )

    def step(
        self,
        state: RobotState,
        plan: Plan | None,
        tracks: np.ndarray,
        t_s: float,
        dt_s: float,
    ) -> tuple[VelocityCommand, SSAInfo]:
        """Compute the command for one control step.

        Args:
            state: current robot state (odometry).
            plan: latest plan from the planner, or ``None``.
            tracks: track table (``TRACK_DTYPE``): estimated agent x, y, vx, vy are used.
            t_s: current time, s (the plan's clock).
            dt_s: control period, s.

        Returns:
            ``(command, info)``: the velocity command for ``/cmd_vel`` and what the SSA did.
        """
        self.counters.incr("steps")
        if self.at_goal(state):
            self.counters.incr("goal_stop")
            u_ref = self.reference.brake(state, dt_s)
        else:
            if plan is None or len(plan.positions_m) == 0:
                self.counters.incr("no_plan")
            u_ref = self.reference.control(state, plan, t_s, dt_s)
        agents_xy, agents_vel = track_columns(tracks)
        escape = self.ssa.params.escape
        # Asked at most once per step: when it starts an escape, it also decides whether to go on.
        answer: list[bool] = []

        def plan_unsafe() -> bool:
            if not answer:
                answer.append(self._plan_unsafe(state, plan, agents_xy, agents_vel, t_s, dt_s))
            return answer[0]

        if not self._escaping:
            u, info = self.ssa.filter(state, u_ref, agents_xy, agents_vel, dt_s)
            self._escaping = escape.enabled and (info.infeasible or plan_unsafe())
        if self._escaping:
            self.counters.incr("escape")
            u_escape = self._escape_reference(state, plan, agents_xy, agents_vel, t_s, dt_s)
            u, info = self.ssa.filter(state, u_escape, agents_xy, agents_vel, dt_s)
            if info.infeasible:
                # No control meets every constraint; the least-violation control is decided by
                # one step's derivatives (and by round-off where the robot at rest has no
                # authority), the escape heading by seconds of prediction: take the latter.
                u = u_escape
            # Keep escaping until no safety index is active, or the plan would turn the robot
            # straight back into the trap it just left.
            self._escaping = info.n_active > 0 or plan_unsafe()
        if not self._escaping:
            self._escape_heading = None
        if info.modified:
            self.counters.incr("modified")
        if info.infeasible:
            self.counters.incr("infeasible")
        if info.n_ignored:
            self.counters.incr("ignored_tracks", info.n_ignored)
        return self.model.command_from_control(state, u, dt_s), info

    def _plan_unsafe(
        self,
        state: RobotState,
        plan: Plan | None,
        agents_xy: np.ndarray,
        agents_vel: np.ndarray,
        t_s: float,
        dt_s: float,
    ) -> bool:
        """With anticipation: whether following the plan (or, without one, braking) from where
        the robot is comes within ``clear_m`` of an agent within ``anticipation_s``: the path
        the robot drives (``anticipation_path`` ``"rollout"``) or the plan's own."""
        escape = self.ssa.params.escape
        if not escape.anticipates:
            return False
        finite = finite_agents(agents_xy, agents_vel)
        agents_xy, agents_vel = agents_xy[finite], agents_vel[finite]
        if escape.anticipation_path == "rollout":
            times = _step_times(escape.anticipation_s, dt_s)
            steps = len(times) - 1
            # The clearance a point ``t`` ahead needs grows to this at the end.
            clear_m = escape.clear_m + escape.clearance_growth_mps * times[-1]
            if self._out_of_reach(state, agents_xy, agents_vel, times[-1], clear_m):
                return False
            path = self.reference.rollout(state, plan, t_s, dt_s, steps)
        elif plan is None or len(plan.positions_m) == 0:
            times = np.linspace(0.0, escape.anticipation_s, escape.n_samples)
            path = np.broadcast_to(state.position, (len(times), 2))
        else:
            times = np.linspace(0.0, escape.anticipation_s, escape.n_samples)
            ahead = plan_positions(plan, t_s + times)
            path = state.position + ahead - ahead[0]
        return (
            path_clearance(path, times, agents_xy, agents_vel, escape.clearance_growth_mps)
            < escape.clear_m
        )

    def _out_of_reach(
        self,
        state: RobotState,
        agents_xy: np.ndarray,
        agents_vel: np.ndarray,
        horizon_s: float,
        clear_m: float,
    ) -> bool:
        """Whether no path the robot can drive within ``horizon_s`` comes within ``clear_m`` of
        any agent at constant velocity: then the rollout need not be computed, its answer would
        be the same (the robot's speed stays within its limits, per axis for the holonomic)."""
        limits = self.model.limits
        v_max = max(limits.v_max_mps, -limits.v_min_mps)
        if isinstance(self.model, HolonomicModel):
            v_max *= math.sqrt(2.0)
        robot_reach = max(v_max, state.speed_mps) * horizon_s
        agent_reach = np.hypot(agents_vel[:, 0], agents_vel[:, 1]) * horizon_s
        distance = np.hypot(agents_xy[:, 0] - state.x_m, agents_xy[:, 1] - state.y_m)
        return bool(np.all(distance - agent_reach - robot_reach > clear_m + 1e-9))

    def _heading_paths(
        self, state: RobotState, dt_s: float
    ) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None:
        """With the rollout anticipation and a unicycle: the paths it drives toward each escape
        heading over the escape's horizon, for :func:`escape_velocity` to score."""
        escape = self.ssa.params.escape
        if escape.anticipation_path != "rollout" or not isinstance(self.model, UnicycleModel):
            return None
        times = _step_times(escape.horizon_s, dt_s)
        return lambda headings: (
            self.reference.heading_rollouts(state, headings, dt_s, len(times) - 1),
            times,
        )

    def _escape_reference(
        self,
        state: RobotState,
        plan: Plan | None,
        agents_xy: np.ndarray,
        agents_vel: np.ndarray,
        t_s: float,
        dt_s: float,
    ) -> np.ndarray:
        """Reference control toward the escape heading, the plan's direction preferred."""
        preferred = None
        if plan is not None and len(plan.positions_m):
            preferred = sample_plan(plan, t_s + dt_s)[1]
        limits = self.model.limits
        turn_rate = limits.yaw_rate_max_radps if isinstance(self.model, UnicycleModel) else math.inf
        # As in the SSA, a track that is not finite says nothing about where to go.
        finite = finite_agents(agents_xy, agents_vel)
        escape = escape_velocity(
            state,
            agents_xy[finite],
            agents_vel[finite],
            preferred,
            self.ssa.params.escape,
            v_max_mps=limits.v_max_mps,
            turn_rate_radps=turn_rate,
            accel_mps2=limits.accel_max_mps2,
            v_min_mps=limits.v_min_mps if isinstance(self.model, UnicycleModel) else 0.0,
            previous_heading_rad=self._escape_heading,
            heading_paths=self._heading_paths(state, dt_s),
        )
        # Only a heading is kept from step to step; braking or backing away is chosen afresh.
        moving = not escape.reverse and bool(np.any(escape.velocity))
        self._escape_heading = (
            math.atan2(escape.velocity[1], escape.velocity[0]) if moving else None
        )
        if escape.reverse:
            # Back away along the heading: the tracking reference never drives backwards.
            lo, hi = self.model.control_bounds(state, dt_s)
            return np.clip(np.array([-limits.accel_max_mps2, 0.0]), lo, hi)
        return self.reference.track_velocity(state, escape.velocity, dt_s)


def _step_times(duration_s: float, dt_s: float) -> np.ndarray:
    """Times ``0, dt, ..., k dt`` of the control steps that cover ``duration_s`` (at least one
    step; a duration a whole number of steps long, up to round-off, takes no extra step)."""
    steps = max(1, math.ceil(duration_s / dt_s - 1e-9))
    return dt_s * np.arange(steps + 1)
