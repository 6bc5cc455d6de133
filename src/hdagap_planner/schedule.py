"""A deterministic model of the asynchronous planner (paper section 7, algorithm 2).

The paper runs DAGap + CFS in a planner thread that hands the latest trajectory to the control
loop; the authors' code lets the simulation run on while the planner thinks, so how many steps a
plan takes, and with it the outcome, follows machine load (PAPER.md). Here planning takes a fixed
``latency_steps`` control steps: a plan started at step ``t`` from the data of step ``t`` steers
from step ``t + latency_steps`` on. The planner then starts again after
``max(latency_steps, min(replan_period_steps, k))`` steps, where ``k`` is the uncertainty
analysis' replan step (the first step at which a safe distance reaches its upper bound).

Because the plan arrives ``latency_steps`` late, it is planned from where the robot will be by
then: the robot's current position moved on by what the active plan prescribes for the latency
(:func:`predicted_start`).
"""

from __future__ import annotations

from dataclasses import dataclass

from hdagap_msgs_py.types import FloatArray, Plan
from hdagap_msgs_py.validation import NON_NEGATIVE, at_least, require
from hdagap_safety.reference import sample_plan


@dataclass(frozen=True)
class ScheduleParams:
    """Planner timing in control steps (defaults: the authors' 5-step replanning)."""

    replan_period_steps: int = 5
    latency_steps: int = 5

    def __post_init__(self) -> None:
        require(self, "schedule", replan_period_steps=at_least(1), latency_steps=NON_NEGATIVE)


class PlanningSchedule:
    """When to start a plan and when its result takes over."""

    def __init__(self, params: ScheduleParams) -> None:
        self.params = params
        self._next_start = 0
        self._deliver_at: int | None = None

    def reset(self) -> None:
        self._next_start = 0
        self._deliver_at = None

    def start_due(self, step: int) -> bool:
        """Whether the planner starts a new plan at this step."""
        return step >= self._next_start

    def started(self, step: int, replan_step: int) -> None:
        """Record that a plan started at ``step``; ``replan_step`` is the uncertainty's ``k``."""
        p = self.params
        self._deliver_at = step + p.latency_steps
        self._next_start = step + max(p.latency_steps, min(p.replan_period_steps, replan_step), 1)

    def delivery_due(self, step: int) -> bool:
        """Whether the pending plan takes over at this step (then it is no longer pending)."""
        if self._deliver_at is not None and step >= self._deliver_at:
            self._deliver_at = None
            return True
        return False


def predicted_start(
    position_xy_m: FloatArray, active: Plan | None, now_s: float, start_s: float
) -> FloatArray:
    """Where the robot will be at ``start_s``: now, plus the active plan's motion until then."""
    if active is None or start_s <= now_s:
        return position_xy_m
    return position_xy_m + sample_plan(active, start_s)[0] - sample_plan(active, now_s)[0]
