"""Peer policies, run by the benchmark beside hdagap on the same seeds and scenarios.

* ``orca``: ORCA (:mod:`hdagap_baselines.orca`) toward the goal among the tracked agents; its
  holonomic velocity drives the robot through the reference's velocity tracking (the unicycle
  turns toward it and drives at its projection on the heading), with no SSA.
* ``ssa_only``: no planner: the reference is the straight line to the goal at full speed,
  re-drawn every control step, filtered by hdagap's own SSA (:mod:`hdagap_safety`).

The static-gap planner, the third peer, is hdagap's ``sgap`` mode.

Sensing is as honest as hdagap's: both peers run the same
:class:`~hdagap_bringup.stack.TrackingCore` on the scan and the odometry, and see only its tracks
(position, velocity, radius), the odometry and the goal. Both are reactive: they act every
control step on that step's tracks, so hdagap's planning latency (a plan steers
``latency_steps`` after its data) does not apply to them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from hdagap_baselines.orca import ORCAParams, orca_velocity, preferred_velocity
from hdagap_bringup.stack import StackParams, TrackingCore
from hdagap_msgs_py.kinematics import RobotModel
from hdagap_msgs_py.types import (
    Counters,
    LaserScanData,
    Plan,
    RobotState,
    VelocityCommand,
    empty_tracks,
)
from hdagap_msgs_py.wire import wire_scan, wire_state
from hdagap_safety.controller import SafetyController
from hdagap_safety.reference import ReferenceController
from hdagap_sim.scenarios import Scenario
from hdagap_tracking.tracker import MultiTargetTracker

PEERS = ("orca", "ssa_only")


@dataclass(frozen=True)
class PeerParams:
    """Parameters of a peer policy.

    Attributes:
        mode: one of ``PEERS``.
        stack: hdagap's parameters, of which the peers use the tracking (``detector``,
            ``tracker``), the velocity tracking (``reference``), the SSA (``ssa_only``) and
            ``goal_tolerance_m``: the peers differ from hdagap in the policy only.
        orca: ORCA's parameters (``orca`` only).
    """

    mode: str
    stack: StackParams = field(default_factory=StackParams)
    orca: ORCAParams = field(default_factory=ORCAParams)

    def __post_init__(self) -> None:
        if self.mode not in PEERS:
            raise ValueError(f"peer {self.mode!r} is not one of {', '.join(PEERS)}")

    @classmethod
    def for_scenario(
        cls, scenario: Scenario, mode: str, stack: StackParams | None = None
    ) -> PeerParams:
        """Defaults for a scenario; ``stack`` (default: the ``full`` stack's for the scenario)
        gives the shared tracking, reference and SSA parameters."""
        stack = stack or StackParams.for_scenario(scenario, "full")
        orca = ORCAParams(
            neighbor_dist_m=stack.planner.consider_range_m,
            robot_radius_m=max(scenario.collision_distance_m - scenario.agent_radius_m, 0.0),
        )
        return cls(mode=mode, stack=stack, orca=orca)


def straight_line_plan(
    odom: RobotState, goal_xy_m: np.ndarray, v_max_mps: float, dt_s: float
) -> Plan:
    """One control step along the straight line to the goal at full speed, stopping on it."""
    to_goal = goal_xy_m - odom.position
    dist = float(np.hypot(to_goal[0], to_goal[1]))
    step = to_goal * (min(v_max_mps * dt_s, dist) / dist) if dist > 0 else np.zeros(2)
    return Plan(odom.stamp_s, dt_s, np.vstack([odom.position, odom.position + step]))


class PeerStack:
    """Tracking and one peer policy for one robot, stepped like
    :class:`~hdagap_bringup.stack.NavigationStack` (same ``step``, counters and timings).

    Attributes:
        tracking: the tracking core (the same as hdagap's).
        safety: the SSA controller (``ssa_only``), else ``None``.
        tracks: the track table of the last step (what the policy used).
        counters: ``orca_infeasible`` (ORCA found no velocity meeting every half-plane).
        timings_s: ``detect_track`` and ``orca`` or ``ssa`` compute times per step, s.
    """

    def __init__(
        self, params: PeerParams, model: RobotModel, goal_xy_m: tuple[float, float], dt_s: float
    ) -> None:
        if dt_s <= 0:
            raise ValueError(f"control period dt_s must be > 0, got {dt_s}")
        self.params = params
        self.model = model
        self.dt_s = dt_s
        self.goal_xy_m = np.asarray(goal_xy_m, dtype=float)
        stack = params.stack
        self.tracking = TrackingCore(stack.detector, stack.tracker)
        self.reference = ReferenceController(model, stack.reference)
        self.safety: SafetyController | None = None
        if params.mode == "ssa_only":
            self.safety = SafetyController(
                model,
                stack.reference,
                stack.ssa,
                goal_xy=(float(goal_xy_m[0]), float(goal_xy_m[1])),
                goal_tolerance_m=stack.goal_tolerance_m,
            )
        self.tracks = empty_tracks()
        self.counters = Counters({"orca_infeasible": 0} if params.mode == "orca" else {})
        policy_timing = "orca" if params.mode == "orca" else "ssa"
        self.timings_s: dict[str, list[float]] = {"detect_track": [], policy_timing: []}

    @property
    def tracker(self) -> MultiTargetTracker:
        return self.tracking.tracker

    def step(self, scan: LaserScanData, odom: RobotState) -> VelocityCommand:
        """One control step at the scan's stamp: returns the command for ``/cmd_vel``."""
        scan, odom = wire_scan(scan), wire_state(odom)
        tracks = self.tracks = self.tracking.step(scan, odom)
        self.timings_s["detect_track"].append(self.tracking.timings_s["detect_track"][-1])
        c0 = time.perf_counter()
        if self.safety is None:
            cmd = self._orca(odom, tracks)
            self.timings_s["orca"].append(time.perf_counter() - c0)
        else:
            cmd = self._ssa_only(self.safety, odom, tracks)
            self.timings_s["ssa"].append(time.perf_counter() - c0)
        return cmd

    def _orca(self, odom: RobotState, tracks: np.ndarray) -> VelocityCommand:
        v_max = self.model.limits.v_max_mps
        to_goal = float(np.hypot(*(self.goal_xy_m - odom.position)))
        if to_goal <= self.params.stack.goal_tolerance_m:
            pref = np.zeros(2)
        else:
            pref = preferred_velocity(odom.position, self.goal_xy_m, v_max, self.dt_s)
        result = orca_velocity(
            odom.position, odom.velocity, pref, tracks, v_max, self.dt_s, self.params.orca
        )
        if result.infeasible:
            self.counters.incr("orca_infeasible")
        u = self.reference.track_velocity(odom, result.velocity, self.dt_s)
        return self.model.command_from_control(odom, u, self.dt_s)

    def _ssa_only(
        self, safety: SafetyController, odom: RobotState, tracks: np.ndarray
    ) -> VelocityCommand:
        plan = straight_line_plan(odom, self.goal_xy_m, self.model.limits.v_max_mps, self.dt_s)
        cmd, _ = safety.step(odom, plan, tracks, odom.stamp_s, self.dt_s)
        return cmd
