"""The high-rate control loop of the paper's section 7: tracking reference, then SSA filter.

Each step: ``u_r`` from :class:`~hdagap_safety.reference.ReferenceController` (a brake when there
is no plan or the goal is reached), filtered by :class:`~hdagap_safety.ssa.SSAFilter` against the
tracked agents, and sent as the velocity it produces after one control step. The SSA sees the
tracker's estimates only, never ground truth (the authors' code did; see PAPER.md), and it still
filters the goal-stop brake: a stopped robot may have to move out of an agent's way.
"""

from __future__ import annotations

import numpy as np

from hdagap_msgs_py.kinematics import RobotModel
from hdagap_msgs_py.types import Counters, Plan, RobotState, VelocityCommand
from hdagap_safety.reference import ReferenceController, ReferenceParams
from hdagap_safety.ssa import SSAFilter, SSAInfo, SSAParams

COUNTER_NAMES = ("steps", "modified", "infeasible", "no_plan", "goal_stop")
"""Counters kept by :class:`SafetyController` (all present from the start, at 0; also
``ignored_tracks`` once a track is ignored)."""


class SafetyController:
    """Reference tracking plus SSA, one call per control step.

    Attributes:
        goal_xy: goal position in ``odom`` (m) or ``None``; within ``goal_tolerance_m`` of it the
            reference brakes. May be reassigned when a new goal arrives.
        goal_tolerance_m: radius of the goal stop, m.
        counters: ``steps``, ``modified`` (SSA changed the control), ``infeasible`` (no control
            met every safety constraint), ``no_plan`` (braked for lack of a plan), ``goal_stop``,
            ``ignored_tracks`` (tracks with a non-finite position or velocity, left out).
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
        agents_xy = np.column_stack([tracks["x"], tracks["y"]])
        agents_vel = np.column_stack([tracks["vx"], tracks["vy"]])
        u, info = self.ssa.filter(state, u_ref, agents_xy, agents_vel, dt_s)
        if info.modified:
            self.counters.incr("modified")
        if info.infeasible:
            self.counters.incr("infeasible")
        if info.n_ignored:
            self.counters.incr("ignored_tracks", info.n_ignored)
        return self.model.command_from_control(state, u, dt_s), info
