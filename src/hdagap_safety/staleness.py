"""Stale inputs of the safety layer: when to stop trusting the plan, the odometry, the tracks.

The safety node turns the newest plan, odometry and tracks into a velocity command every
control step. When one of them stops coming (a node died, a link dropped, a bag ended) the
command must not go on as if nothing happened:

* **plan** older than ``plan_timeout_s`` (measured from the time it took over): it is no
  longer followed; the robot brakes as it does without a plan, still filtered by the SSA
  against the (fresh) tracks, so that it may still move out of an agent's way.
* **odometry** older than ``odom_timeout_s`` than the tracks it is paired with, or **tracks**
  older than ``scan_timeout_s`` on the node's clock (also: none arriving at all): the SSA has
  no current state or no current view of the crowd, so the robot brakes blindly from its last
  command at the largest deceleration (:func:`braking_command`): speed down by
  ``accel_max * dt`` each control step, yaw rate zero.

Times are on the node's clock: sim time in simulation, where the lockstep simulator does not
advance without the step's answer, so no input can go stale while it waits (and the answer
to every step that does arrive is sent, stale or not). Each episode of staleness is counted
and reported once (:class:`StalenessMonitor`); fresh data ends it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hdagap_msgs_py.kinematics import RobotModel
from hdagap_msgs_py.types import Counters, VelocityCommand

INPUTS = ("plan", "odom", "scan")
"""The inputs whose age is watched, in the order they are reported."""


@dataclass(frozen=True)
class StalenessParams:
    """Ages beyond which the safety node stops trusting an input (node clock, s).

    Attributes:
        plan_timeout_s: a plan this long after it took over is dropped. Plans take over every
            ``max(latency, min(replan_period, k))`` control steps (0.5 s with the defaults);
            1.0 s lets one plan be late and stops the robot when the planner misses a second.
        odom_timeout_s: odometry this much older than the tracks it is paired with is stale;
            five control steps.
        scan_timeout_s: tracks (hence scans) this old on the node's clock are stale, and with
            none arriving for this long the node brakes on its own; five control steps.
    """

    plan_timeout_s: float = 1.0
    odom_timeout_s: float = 0.5
    scan_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        bad = [
            name
            for name in ("plan_timeout_s", "odom_timeout_s", "scan_timeout_s")
            if not getattr(self, name) > 0 or not math.isfinite(getattr(self, name))
        ]
        if bad:
            raise ValueError(f"staleness timeout(s) {', '.join(bad)} must be > 0 in {self}")


def braking_command(last: VelocityCommand, model: RobotModel, dt_s: float) -> VelocityCommand:
    """The next command of a blind stop: the last command's velocity, shortened by the
    largest speed change one control step allows (``accel_max * dt``), yaw rate zero.

    ``/cmd_vel`` is a velocity, so braking is a ramp of commands. Shortening the velocity
    vector by ``accel_max * dt`` keeps its direction and changes no component by more than
    that, which both the unicycle's speed limit and the holonomic limits (per axis of
    ``base_link``) allow.
    """
    speed = math.hypot(last.linear_x_mps, last.linear_y_mps)
    if not math.isfinite(speed) or speed <= model.limits.accel_max_mps2 * dt_s:
        return VelocityCommand()
    scale = 1.0 - model.limits.accel_max_mps2 * dt_s / speed
    return VelocityCommand(last.linear_x_mps * scale, last.linear_y_mps * scale, 0.0)


class StalenessMonitor:
    """Which inputs are stale, with each episode of staleness counted and reported once.

    Attributes:
        params: the timeouts.
        stale: the inputs stale at the last check.
        counters: ``stale_<input>``: episodes of staleness (not steps).
    """

    def __init__(self, params: StalenessParams | None = None) -> None:
        self.params = params or StalenessParams()
        self.stale: frozenset[str] = frozenset()
        self.counters = Counters()

    def check(
        self,
        now_s: float,
        *,
        plan_stamp_s: float | None = None,
        odom_age_s: float | None = None,
        tracks_stamp_s: float | None = None,
    ) -> tuple[frozenset[str], tuple[str, ...]]:
        """Update the stale set from the ages of the inputs given (the others keep their state).

        Args:
            now_s: the node's time, s.
            plan_stamp_s: when the followed plan took over.
            odom_age_s: how much older the odometry is than the tracks it serves (NaN for
                odometry that is no use, e.g. non-finite).
            tracks_stamp_s: the stamp of the newest tracks.

        Returns:
            ``(stale, started)``: the stale inputs, and those that have just become stale
            (report these once).
        """
        p = self.params
        stale = set(self.stale)
        for name, is_stale in (
            ("plan", None if plan_stamp_s is None else now_s - plan_stamp_s > p.plan_timeout_s),
            ("odom", None if odom_age_s is None else not odom_age_s <= p.odom_timeout_s),
            (
                "scan",
                None if tracks_stamp_s is None else now_s - tracks_stamp_s > p.scan_timeout_s,
            ),
        ):
            if is_stale is True:
                stale.add(name)
            elif is_stale is False:
                stale.discard(name)
        started = tuple(name for name in INPUTS if name in stale and name not in self.stale)
        for name in started:
            self.counters.incr(f"stale_{name}")
        self.stale = frozenset(stale)
        return self.stale, started

    def reset(self) -> None:
        """Forget the stale set (the clock jumped back: the old ages mean nothing)."""
        self.stale = frozenset()
