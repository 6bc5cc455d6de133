"""The navigation stack composed in one process, in lockstep: what the node graph runs, minus DDS.

Per control step, exactly as the nodes do it: detect agents in the scan and update the tracks
(tracking node); when the planning schedule says so, compute robust safe distances (uncertainty
node) and a plan (planner node) that takes over ``latency_steps`` later; then reference tracking +
SSA turn the active plan into a velocity command (safety node). Only the scan, the odometry and
the goal go in; ground truth never does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from hdagap_msgs_py.kinematics import RobotModel
from hdagap_msgs_py.types import (
    Counters,
    LaserScanData,
    Plan,
    RobotState,
    VelocityCommand,
    empty_tracks,
)
from hdagap_planner.planner import MODES, HDAGapPlanner, PlannerParams, PlanResult
from hdagap_planner.schedule import PlanningSchedule, ScheduleParams, predicted_start
from hdagap_safety.controller import SafetyController
from hdagap_safety.reference import ReferenceParams
from hdagap_safety.ssa import SSAParams
from hdagap_sim.scenarios import Scenario
from hdagap_tracking.detection import DetectorParams, detect_agents_with_covariance
from hdagap_tracking.tracker import MultiTargetTracker, TrackerParams
from hdagap_tracking.uncertainty import UncertaintyParams, robust_safe_distances

TIMED_MODULES = ("detect_track", "uncertainty", "dagap", "cfs", "plan_total", "ssa")


@dataclass(frozen=True)
class StackParams:
    """Parameters of every stage. ``mode`` selects the paper's ablation (table II)."""

    mode: str = "full"
    detector: DetectorParams = field(default_factory=DetectorParams)
    tracker: TrackerParams = field(default_factory=TrackerParams)
    uncertainty: UncertaintyParams = field(default_factory=UncertaintyParams)
    planner: PlannerParams = field(default_factory=PlannerParams)
    schedule: ScheduleParams = field(default_factory=ScheduleParams)
    reference: ReferenceParams = field(default_factory=ReferenceParams)
    ssa: SSAParams = field(default_factory=SSAParams)
    goal_tolerance_m: float = 0.02

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r} is not one of {', '.join(MODES)}")

    @property
    def uses_ssa(self) -> bool:
        return self.mode == "full"

    @classmethod
    def for_scenario(cls, scenario: Scenario, mode: str = "full") -> StackParams:
        """Defaults adapted to what the robot knows of itself and its sensor (never the crowd's
        ground truth): step, speed limit, sensor range and noise, and the assumed agent radius."""
        base = cls(mode=mode)
        horizon = base.planner.horizon_steps
        return replace(
            base,
            detector=replace(
                base.detector,
                agent_radius_m=scenario.agent_radius_m,
                # A noiseless simulated lidar still has the fit's rounding: keep a 1 mm floor.
                range_noise_sigma_m=max(scenario.range_noise_sigma_m, 1e-3),
            ),
            tracker=replace(base.tracker, agent_radius_m=scenario.agent_radius_m),
            uncertainty=replace(
                base.uncertainty,
                dt_s=scenario.dt_s,
                horizon_steps=horizon + base.schedule.latency_steps,
            ),
            planner=replace(
                base.planner, mode=mode, dt_s=scenario.dt_s, v_max_mps=scenario.v_max_mps
            ),
        )


class NavigationStack:
    """Tracking, uncertainty, planning and safety for one robot, stepped in lockstep."""

    def __init__(
        self, params: StackParams, model: RobotModel, goal_xy_m: tuple[float, float], dt_s: float
    ) -> None:
        self.params = params
        self.dt_s = dt_s
        self.goal_xy_m = np.asarray(goal_xy_m, dtype=float)
        self.tracker = MultiTargetTracker(params.tracker)
        self.planner = HDAGapPlanner(params.planner)
        self.schedule = PlanningSchedule(params.schedule)
        self.safety = SafetyController(
            model,
            params.reference,
            params.ssa,
            goal_xy=(float(goal_xy_m[0]), float(goal_xy_m[1])),
            goal_tolerance_m=params.goal_tolerance_m,
        )
        self.active_plan: Plan | None = None
        self.pending: PlanResult | None = None
        self.last_result: PlanResult | None = None
        self.step_index = 0
        self.timings_s: dict[str, list[float]] = {m: [] for m in TIMED_MODULES}
        self.counters = Counters()
        self._no_tracks = empty_tracks()

    def step(self, scan: LaserScanData, odom: RobotState) -> VelocityCommand:
        """One control step at the scan's stamp: returns the command for ``/cmd_vel``."""
        t = self.step_index
        now = scan.stamp_s
        clock = time.perf_counter

        c0 = clock()
        detections, covariances = detect_agents_with_covariance(scan, odom, self.params.detector)
        self.tracker.update(
            detections, scan.stamp_s, odom.position, scan.range_max_m, covariances
        )
        tracks = self.tracker.tracks()
        self.timings_s["detect_track"].append(clock() - c0)

        self._deliver(t)
        if self.schedule.start_due(t):
            self._start_plan(t, now, odom, tracks)
        self._deliver(t)

        c0 = clock()
        agents = tracks if self.params.uses_ssa else self._no_tracks
        cmd, info = self.safety.step(odom, self.active_plan, agents, now, self.dt_s)
        self.timings_s["ssa"].append(clock() - c0)
        if info.infeasible:
            self.counters.incr("ssa_infeasible")
        if info.modified:
            self.counters.incr("ssa_modified")
        self.step_index += 1
        return cmd

    def _deliver(self, t: int) -> None:
        if self.pending is not None and self.schedule.delivery_due(t):
            self.active_plan = self.pending.plan
            self.last_result = self.pending
            self.pending = None

    def _start_plan(self, t: int, now: float, odom: RobotState, tracks: np.ndarray) -> None:
        p = self.params
        c0 = time.perf_counter()
        safe = robust_safe_distances(tracks, p.uncertainty, now)
        c1 = time.perf_counter()
        start_s = now + p.schedule.latency_steps * self.dt_s
        start_xy = predicted_start(odom.position, self.active_plan, now, start_s)
        result = self.planner.plan(start_xy, start_s, tracks, now, safe, self.goal_xy_m)
        c2 = time.perf_counter()
        self.timings_s["uncertainty"].append(c1 - c0)
        self.timings_s["dagap"].append(result.timing_s["dagap"])
        self.timings_s["cfs"].append(result.timing_s["cfs"])
        self.timings_s["plan_total"].append(c2 - c0)
        self.counters.incr("plans")
        for flag in ("straight_line", "no_open_gap", "cfs_failed"):
            if getattr(result, flag):
                self.counters.incr(flag)
        self.pending = result
        self.schedule.started(t, safe.replan_step)
