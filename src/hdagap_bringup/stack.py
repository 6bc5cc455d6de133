"""The navigation stack: one pure core per node, and their lockstep composition in one process.

The graph's nodes and the in-process benchmark run the same cores:

* :class:`TrackingCore` (tracking node): detect agents in the scan, update the Kalman tracks;
* :func:`~hdagap_tracking.uncertainty.robust_safe_distances` (uncertainty node);
* :class:`PlanningCore` (planner node): when the planning schedule says so, a plan from the
  tracks, their safe distances and the odometry, which takes over ``latency_steps`` later;
* :class:`SafetyCore` (safety node): adopts each plan once the clock reaches its stamp, then
  reference tracking + SSA turn the active plan into the velocity command.

:class:`NavigationStack` composes them per control step, exactly as the graph does in lockstep,
and feeds them what the nodes would decode from the messages (:mod:`hdagap_msgs_py.wire`): times
in nanoseconds, float32 scans, odometry via its quaternion and body-frame twist, plans via
``nav_msgs/Path``. Only the scan, the odometry and the goal go in; ground truth never does.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from hdagap_msgs_py.kinematics import RobotModel
from hdagap_msgs_py.scan_check import MEANING, ScanSanitizer, covers_full_circle
from hdagap_msgs_py.types import (
    STOP,
    Counters,
    FloatArray,
    LaserScanData,
    Plan,
    RobotState,
    SafeDistances,
    VelocityCommand,
    empty_tracks,
)
from hdagap_msgs_py.validation import POSITIVE, one_of, require
from hdagap_msgs_py.wire import wire_plan, wire_scan, wire_state
from hdagap_planner.planner import MODES, HDAGapPlanner, PlannerParams, PlanResult
from hdagap_planner.schedule import PlanningSchedule, ScheduleParams, predicted_start
from hdagap_safety.controller import SafetyController
from hdagap_safety.reference import ReferenceParams
from hdagap_safety.ssa import SSAParams
from hdagap_safety.staleness import StalenessMonitor, StalenessParams, braking_command
from hdagap_sim.scenarios import Scenario
from hdagap_tracking.beams import BeamScan
from hdagap_tracking.detection import DetectorParams, detect_agents_with_covariance
from hdagap_tracking.tracker import MultiTargetTracker, TrackerParams
from hdagap_tracking.uncertainty import UncertaintyParams, robust_safe_distances

TRACKING_CAUSES: dict[str, str] = {
    **MEANING,
    "odom.non_finite": "the odometry paired with the scan is not finite: the tracks coast",
}
"""What :class:`TrackingCore` may report about a scan (:attr:`TrackingCore.last_causes`)."""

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
    staleness: StalenessParams = field(default_factory=StalenessParams)
    goal_tolerance_m: float = 0.02

    def __post_init__(self) -> None:
        require(self, "stack", mode=one_of(*MODES), goal_tolerance_m=POSITIVE)

    @property
    def uses_ssa(self) -> bool:
        return self.mode == "full"

    @classmethod
    def for_scenario(cls, scenario: Scenario, mode: str = "full") -> StackParams:
        """The scenario's stack profile (:data:`STACK_PROFILES`) adapted to what the robot knows
        of itself and its sensor (never the crowd's ground truth): step, speed limit, sensor
        range and noise, and the assumed agent radius."""
        base = replace(STACK_PROFILES[scenario.stack_profile], mode=mode)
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


def _human_profile() -> StackParams:
    """A human-scale robot among people: 0.2 m radius, 1 m/s, 8 m lidar with 2 cm noise,
    people as 0.3 m discs walking at up to ~2 m/s (collision at a centre distance of 0.5 m).

    Each paper-scale length is restated for this robot; where the paper's value follows from a
    rule (a margin over the collision distance, a multiple of the noise) the same rule is used.
    """
    paper = StackParams()
    collision_m = 0.5
    return replace(
        paper,
        detector=replace(
            paper.detector,
            # Hit points on one person are at most ~0.14 m apart (1 degree at 8 m), more only
            # at grazing incidence; people walking abreast leave ~0.1 m between them, which the
            # extent and split tests separate.
            jump_threshold_m=0.3,
            min_split_separation_m=0.15,
            # A few beams on a person at 8 m fix the centre to a few cm only.
            max_detection_sigma_m=0.15,
            covariance_floor_m=0.01,
            split_covariance_floor_m=0.05,
        ),
        tracker=replace(
            paper.tracker,
            # People turn and change pace: velocity variance grows by (0.22 m/s)^2 per second.
            process_noise_q_m2ps3=0.05,
            measurement_sigma_m=0.03,
            initial_velocity_sigma_mps=1.0,
            max_position_sigma_m=0.5,
            visibility_margin_m=0.1,
            # The beam update lost at this scale in its first, ungated version (eth seeds 0-9:
            # 7 episodes gained, 18 lost) and gained nothing gated (8 gained, 10 lost);
            # docs/experiments.md.
            beam_update=False,
        ),
        uncertainty=replace(
            paper.uncertainty,
            r_ins_m=collision_m + 0.1,
            # Screened at 0.8, 1.2 and 1.4 m on fresh eth and hotel seeds: wider collided more,
            # narrower changed little (docs/experiments.md).
            d_safe_max_m=1.0,
            # Honest for the prediction as it is: 1.4-4.4 % of the people beyond the 95 % bound
            # 0.5-3 s ahead on eth (scripts/bound_coverage.py).
            process_noise_q_m2ps3=0.05,
            # Not measured at this scale: the cap of 1.0 m stays fixed.
            crowd_step_m=0.0,
        ),
        planner=replace(
            paper.planner,
            r_ins_m=collision_m + 0.1,
            consider_range_m=8.0,
            # Off, as in the paper's profile; if switched on, the escape's clearance and horizon.
            escape_room_m=collision_m + 0.3,
            escape_room_s=4.0,
            gap=replace(
                paper.planner.gap,
                min_width_m=0.2,
                virtual_range_m=8.0,
                virtual_radius_m=collision_m + 0.1,
                gap_goal_range_m=5.0,
            ),
            dagap=replace(paper.planner.dagap, step_m=0.095, repulsion_range_m=0.4),
            cfs=replace(paper.planner.cfs, constraint_range_m=1.0),
        ),
        # The escape's clearance is a centre distance like the collision rule's. People faster
        # than the robot reach it long before the SSA's index is active: anticipate 2 s.
        ssa=replace(
            paper.ssa,
            d_min_m=collision_m + 0.2,
            k=0.3,
            # With anticipation the candidates change as the people move; holding a heading
            # until another clears by a tenth of 0.8 m kept the robot on stale ones.
            escape=replace(
                paper.ssa.escape,
                clear_m=collision_m + 0.3,
                # People walking at the robot close at metres per second: 4 s is ample (6 and
                # 8 s collided more on fresh eth seeds; docs/experiments.md).
                horizon_s=4.0,
                anticipation_s=2.0,
                switch_fraction=0.0,
                # A person's constant-velocity prediction is off by a median of ~0.15 m per
                # second ahead in ETH and ~0.1 m in Hotel (scripts/prediction_error.py): a pass
                # 2 s ahead needs 0.2 m more.
                clearance_growth_mps=0.1,
            ),
        ),
        goal_tolerance_m=0.2,
    )


STACK_PROFILES: dict[str, StackParams] = {"paper": StackParams(), "human": _human_profile()}
"""The stack-parameter profile a scenario names (``Scenario.stack_profile``)."""


def scan_sector(scan: LaserScanData, yaw_rad: float) -> tuple[float, float] | None:
    """First and last beam bearing in ``odom`` of a scan covering a sector, ``None`` for a full
    circle (beams spanning 2 pi to within half an increment)."""
    n = len(scan.ranges_m)
    if n == 0 or covers_full_circle(n, scan.angle_increment_rad):
        return None
    ends = sorted((scan.angle_min_rad, scan.angle_min_rad + scan.angle_increment_rad * (n - 1)))
    return (yaw_rad + ends[0], yaw_rad + ends[1])


class TrackingCore:
    """Scan + odometry -> confirmed tracks (the tracking node's work).

    Every scan first goes through :class:`~hdagap_msgs_py.scan_check.ScanSanitizer`; what it
    found is counted (``scan.<cause>``) and kept in :attr:`last_causes` for the node to report.
    A rejected scan, or one paired with non-finite odometry (``odom.non_finite``), is a step
    without measurement: the tracks coast through it (nothing is expected to be seen, so no
    miss counts), and a stamp older than the previous one resets the tracks (the tracker's
    ``tracker.time_reset``).

    Attributes:
        tracker: the multi-target tracker (its counters are the tracking node's).
        sanitizer: the scan checks (it remembers the previous stamp and beam layout).
        counters: ``scan.<cause>`` per checked scan, ``odom.non_finite``.
        last_causes: the causes found in the last scan (plus ``odom.non_finite``).
        last_detections_m: (k, 2) the agents detected in the last scan, in ``odom`` (none when
            it was rejected).
        timings_s: ``detect_track`` compute time per scan, s.
    """

    def __init__(self, detector: DetectorParams, tracker: TrackerParams) -> None:
        self.detector = detector
        self.tracker = MultiTargetTracker(tracker)
        self.sanitizer = ScanSanitizer()
        self.counters = Counters()
        self.last_causes: tuple[str, ...] = ()
        self.last_detections_m: FloatArray = np.zeros((0, 2))
        self.timings_s: dict[str, list[float]] = {"detect_track": []}

    def step(self, scan: LaserScanData, odom: RobotState) -> np.ndarray:
        """Update the tracks with one scan taken at ``odom``'s pose; returns the track table."""
        c0 = time.perf_counter()
        checked = self.sanitizer.check(scan)
        causes = checked.causes
        for cause in causes:
            self.counters.incr(f"scan.{cause}")
        pose = (odom.x_m, odom.y_m, odom.yaw_rad)
        if not all(np.isfinite(pose)):
            self.counters.incr("odom.non_finite")
            causes = (*causes, "odom.non_finite")
        self.last_causes = causes
        if checked.scan is None or "odom.non_finite" in causes:
            # Predict only: with a sensor range of zero no track is expected to be seen.
            origin = np.zeros(2) if "odom.non_finite" in causes else odom.position
            self.last_detections_m = np.zeros((0, 2))
            self.tracker.update(self.last_detections_m, checked.stamp_s, origin, 0.0)
        else:
            scan = checked.scan
            detections, covariances = detect_agents_with_covariance(scan, odom, self.detector)
            self.last_detections_m = detections
            beams = (
                BeamScan.from_scan(scan, odom, self.detector.range_noise_sigma_m)
                if self.tracker.params.beam_update
                else None
            )
            self.tracker.update(
                detections,
                scan.stamp_s,
                odom.position,
                scan.range_max_m,
                covariances,
                sensor_sector_rad=scan_sector(scan, odom.yaw_rad),
                beams=beams,
            )
        tracks = self.tracker.tracks()
        self.timings_s["detect_track"].append(time.perf_counter() - c0)
        return tracks


class PlanningCore:
    """The planner node's work: the planning schedule, DAGap + CFS, and the active plan.

    Control steps are numbered by time (``round(stamp / dt)``), so the node and the in-process
    stack count them alike. A plan started at step ``t`` is stamped ``t + latency_steps``: the
    time it takes over, which is when :class:`SafetyCore` adopts it. The core keeps the plan that
    is active at each step itself, since the next plan starts from where that one will have led
    the robot (:func:`~hdagap_planner.schedule.predicted_start`).

    Attributes:
        goal_xy_m: the goal in ``odom`` (m), or ``None`` until one is known.
        active_plan: the plan steering the robot at the last step.
        last_result: the latest plan that took over, with what explains it.
        counters: ``plans``, ``straight_line``, ``no_open_gap``, ``cfs_failed``, ``time_reset``.
        timings_s: ``dagap``, ``cfs`` and ``plan`` compute times per plan, s.
    """

    def __init__(
        self,
        planner: PlannerParams,
        schedule: ScheduleParams,
        goal_xy_m: tuple[float, float] | None = None,
    ) -> None:
        self.params = planner
        self.schedule_params = schedule
        self.planner = HDAGapPlanner(planner)
        self.schedule = PlanningSchedule(schedule)
        self.goal_xy_m: FloatArray | None = (
            None if goal_xy_m is None else np.asarray(goal_xy_m, float)
        )
        self.active_plan: Plan | None = None
        self.pending: PlanResult | None = None
        self.last_result: PlanResult | None = None
        self.counters = Counters()
        self.timings_s: dict[str, list[float]] = {"dagap": [], "cfs": [], "plan": []}

    def reset(self) -> None:
        """Forget the schedule and the plans (the clock jumped back: they belong to another
        timeline); the goal stays."""
        self.schedule.reset()
        self.active_plan = self.pending = None
        self.counters.incr("time_reset")

    def step_index(self, stamp_s: float) -> int:
        """The control step of a time on the plan's clock."""
        return round(stamp_s / self.params.dt_s)

    def due(self, stamp_s: float) -> bool:
        """Whether the step at ``stamp_s`` starts a plan (then it needs the safe distances)."""
        return self.schedule.start_due(self.step_index(stamp_s))

    def step(
        self,
        stamp_s: float,
        odom: RobotState,
        tracks: np.ndarray,
        safe: SafeDistances | None,
    ) -> PlanResult | None:
        """Advance the schedule to the step at ``stamp_s``; plan if it is due.

        Args:
            stamp_s: time of the tracks (the control step's time), s.
            odom: robot state at ``stamp_s``.
            tracks: the track table at ``stamp_s``.
            safe: robust safe distances of ``tracks``; required when :meth:`due`.

        Returns:
            The new plan (stamped with the time it takes over), or ``None`` if none started.

        Raises:
            ValueError: a plan is due but ``safe`` is missing or no goal is known.
        """
        t = self.step_index(stamp_s)
        self._deliver(t)
        result = None
        if self.schedule.start_due(t):
            if safe is None or self.goal_xy_m is None:
                raise ValueError("a plan is due: it needs the safe distances and a goal")
            c0 = time.perf_counter()
            start_s = stamp_s + self.schedule_params.latency_steps * self.params.dt_s
            start_xy = predicted_start(odom.position, self.active_plan, stamp_s, start_s)
            result = self.planner.plan(start_xy, start_s, tracks, stamp_s, safe, self.goal_xy_m)
            self.timings_s["plan"].append(time.perf_counter() - c0)
            self.timings_s["dagap"].append(result.timing_s["dagap"])
            self.timings_s["cfs"].append(result.timing_s["cfs"])
            self.counters.incr("plans")
            for flag in ("straight_line", "no_open_gap", "cfs_failed"):
                if getattr(result, flag):
                    self.counters.incr(flag)
            self.pending = result
            self.schedule.started(t, safe.replan_step)
            # With no latency the plan steers from this very step.
            self._deliver(t)
        return result

    def _deliver(self, t: int) -> None:
        if self.pending is not None and self.schedule.delivery_due(t):
            self.active_plan = self.pending.plan
            self.last_result = self.pending
            self.pending = None


class SafetyCore:
    """The safety node's work: adopt plans when they take over, then reference + SSA.

    Stale inputs (:mod:`hdagap_safety.staleness`) stop the robot: a stale plan is dropped (the
    robot brakes as without a plan, SSA-filtered); stale or non-finite odometry, or stale
    tracks, give a blind braking ramp from the last command. When no tracks come at all the
    node asks :meth:`idle` for that ramp. A step stamped before the previous one (the clock
    jumped back) drops the plans and any escape in progress, which belong to the old timeline.

    Attributes:
        controller: reference tracking + SSA (its counters are the safety node's).
        active_plan: the plan being followed, or ``None``.
        staleness: which inputs are stale (its counters: episodes, ``stale_<input>``).
        last_command: the last command returned.
        newly_stale: the inputs that became stale at the last call (to report once).
        counters: ``ssa_modified``, ``ssa_infeasible``, ``stale_stop_steps`` (blind braking
            commands), ``time_reset``, ``rejected_plans``, and the staleness episodes.
        timings_s: ``ssa`` compute time per control step, s.
    """

    def __init__(
        self,
        model: RobotModel,
        reference: ReferenceParams,
        ssa: SSAParams,
        dt_s: float,
        *,
        uses_ssa: bool = True,
        goal_xy_m: tuple[float, float] | None = None,
        goal_tolerance_m: float = 0.02,
        staleness: StalenessParams | None = None,
    ) -> None:
        if dt_s <= 0:
            raise ValueError(f"control period dt_s must be > 0, got {dt_s}")
        self.model = model
        self.dt_s = dt_s
        self.uses_ssa = uses_ssa
        self.controller = SafetyController(
            model, reference, ssa, goal_xy=goal_xy_m, goal_tolerance_m=goal_tolerance_m
        )
        self.active_plan: Plan | None = None
        self._waiting: list[Plan] = []
        self._no_tracks = empty_tracks()
        self.staleness = StalenessMonitor(staleness)
        self.last_command = STOP
        self.newly_stale: tuple[str, ...] = ()
        self._last_stamp_s: float | None = None
        self._last_command_s: float | None = None
        self._counters = Counters()
        self.timings_s: dict[str, list[float]] = {"ssa": []}

    @property
    def counters(self) -> Counters:
        return Counters({**self._counters.values, **self.staleness.counters.values})

    def set_goal(self, goal_xy_m: tuple[float, float]) -> None:
        self.controller.goal_xy = goal_xy_m

    def offer(self, plan: Plan) -> None:
        """A new plan: it is adopted at the first step at or after its stamp.

        A plan with a waypoint, stamp or step that is not finite (or a step <= 0) cannot be
        followed: it is dropped and counted (``rejected_plans``), and the active one stays.
        """
        usable = (
            math.isfinite(plan.stamp_s)
            and math.isfinite(plan.dt_s)
            and plan.dt_s > 0
            and bool(np.isfinite(plan.positions_m).all())
        )
        if not usable:
            self._counters.incr("rejected_plans")
            return
        self._waiting.append(plan)
        self._waiting.sort(key=lambda p: p.stamp_s)

    def step(
        self,
        stamp_s: float,
        odom: RobotState,
        tracks: np.ndarray,
        now_s: float | None = None,
    ) -> VelocityCommand:
        """The velocity command of the control step at ``stamp_s`` (the tracks' stamp).

        Args:
            stamp_s: the tracks' stamp, s.
            odom: the robot state paired with them.
            tracks: the track table.
            now_s: the node's clock, s (default ``stamp_s``: the in-process stack, where
                nothing is late).
        """
        if self._last_stamp_s is not None and stamp_s < self._last_stamp_s:
            self._counters.incr("time_reset")
            self.active_plan, self._waiting = None, []
            self.staleness.reset()
            self.controller.reset()
            self._last_command_s = None
        self._last_stamp_s = stamp_s
        # Half a step of slack: a stamp computed as t + latency may round either side of the
        # step's own nanosecond time, and the plan belongs to that step either way.
        due = [p for p in self._waiting if p.stamp_s <= stamp_s + 0.5 * self.dt_s]
        if due:
            self.active_plan = due[-1]
            self._waiting = self._waiting[len(due) :]
        now = stamp_s if now_s is None else max(now_s, stamp_s)
        pose = (odom.x_m, odom.y_m, odom.yaw_rad, odom.vx_mps, odom.vy_mps)
        stale, self.newly_stale = self.staleness.check(
            now,
            plan_stamp_s=None if self.active_plan is None else self.active_plan.stamp_s,
            odom_age_s=stamp_s - odom.stamp_s if all(map(math.isfinite, pose)) else math.nan,
            tracks_stamp_s=stamp_s,
        )
        c0 = time.perf_counter()
        if "odom" in stale or "scan" in stale:
            cmd = braking_command(self.last_command, self.model, self.dt_s)
            self._counters.incr("stale_stop_steps")
        else:
            plan = None if "plan" in stale else self.active_plan
            agents = tracks if self.uses_ssa else self._no_tracks
            cmd, info = self.controller.step(odom, plan, agents, stamp_s, self.dt_s)
            if info.infeasible:
                self._counters.incr("ssa_infeasible")
            if info.modified:
                self._counters.incr("ssa_modified")
        self.timings_s["ssa"].append(time.perf_counter() - c0)
        self.last_command, self._last_command_s = cmd, now
        return cmd

    def idle(self, now_s: float) -> VelocityCommand | None:
        """The braking command due at ``now_s`` while no tracks arrive, if any.

        ``None`` until the newest tracks are older than ``scan_timeout_s``, and between two
        commands of the ramp (one per control step of the node's clock).
        """
        if self._last_stamp_s is None or self._last_command_s is None:
            return None
        stale, self.newly_stale = self.staleness.check(now_s, tracks_stamp_s=self._last_stamp_s)
        since = now_s - self._last_command_s
        if "scan" not in stale or 0.0 <= since < self.dt_s * (1.0 - 1e-6):
            return None
        self.last_command = braking_command(self.last_command, self.model, self.dt_s)
        self._last_command_s = now_s
        self._counters.incr("stale_stop_steps")
        return self.last_command


class OdometryBuffer:
    """Recent odometry, to pair a scan or a track table with the robot state of its time.

    A message stamped ``T`` is paired once odometry stamped ``T`` or later has arrived (odometry
    comes in order, so nothing older is still on its way), with the latest state stamped at or
    before ``T``: in the simulator that is the state of the very step. Odometry older than the
    newest (a bag looping, a restarted simulator) empties the buffer: the states it held belong
    to another timeline.
    """

    def __init__(self, capacity: int = 200) -> None:
        self._states: deque[RobotState] = deque(maxlen=capacity)

    def add(self, state: RobotState) -> None:
        """Keep a state; one older than the newest (the clock jumped back) starts afresh."""
        if self._states and state.stamp_s < self._states[-1].stamp_s:
            self._states.clear()
        self._states.append(state)

    @property
    def latest(self) -> RobotState | None:
        return self._states[-1] if self._states else None

    def pair(self, stamp_s: float) -> RobotState | None:
        """The state for a message stamped ``stamp_s``, or ``None`` while it may still come."""
        if not self._states or self._states[-1].stamp_s < stamp_s:
            return None
        return self.at_or_before(stamp_s)

    def at_or_before(self, stamp_s: float) -> RobotState | None:
        """The latest state stamped at or before ``stamp_s`` (``None`` if there is none)."""
        for state in reversed(self._states):
            if state.stamp_s <= stamp_s:
                return state
        return None


class NavigationStack:
    """Tracking, uncertainty, planning and safety for one robot, stepped in lockstep.

    Attributes:
        tracks: the track table of the last step (what planning and SSA used).
    """

    def __init__(
        self, params: StackParams, model: RobotModel, goal_xy_m: tuple[float, float], dt_s: float
    ) -> None:
        self.params = params
        self.dt_s = dt_s
        self.goal_xy_m = np.asarray(goal_xy_m, dtype=float)
        goal = (float(goal_xy_m[0]), float(goal_xy_m[1]))
        self.tracking = TrackingCore(params.detector, params.tracker)
        self.planning = PlanningCore(params.planner, params.schedule, goal)
        self.safety_core = SafetyCore(
            model,
            params.reference,
            params.ssa,
            dt_s,
            uses_ssa=params.uses_ssa,
            goal_xy_m=goal,
            goal_tolerance_m=params.goal_tolerance_m,
            staleness=params.staleness,
        )
        self.step_index = 0
        self.tracks = empty_tracks()
        self.timings_s: dict[str, list[float]] = {m: [] for m in TIMED_MODULES}

    @property
    def tracker(self) -> MultiTargetTracker:
        return self.tracking.tracker

    @property
    def planner(self) -> HDAGapPlanner:
        return self.planning.planner

    @property
    def schedule(self) -> PlanningSchedule:
        return self.planning.schedule

    @property
    def pending(self) -> PlanResult | None:
        return self.planning.pending

    @property
    def safety(self) -> SafetyController:
        return self.safety_core.controller

    @property
    def active_plan(self) -> Plan | None:
        return self.safety_core.active_plan

    @property
    def last_result(self) -> PlanResult | None:
        return self.planning.last_result

    @property
    def counters(self) -> Counters:
        """Scan-check, planning and safety event counters (the tracker and the controller keep
        their own)."""
        return Counters(
            {
                **self.tracking.counters.values,
                **self.planning.counters.values,
                **self.safety_core.counters.values,
            }
        )

    def step(self, scan: LaserScanData, odom: RobotState) -> VelocityCommand:
        """One control step at the scan's stamp: returns the command for ``/cmd_vel``."""
        scan, odom = wire_scan(scan), wire_state(odom)
        now = scan.stamp_s
        tracks = self.tracks = self.tracking.step(scan, odom)
        self.timings_s["detect_track"].append(self.tracking.timings_s["detect_track"][-1])

        safe = None
        if self.planning.due(now):
            c0 = time.perf_counter()
            safe = robust_safe_distances(tracks, self.params.uncertainty, now)
            self.timings_s["uncertainty"].append(time.perf_counter() - c0)
        result = self.planning.step(now, odom, tracks, safe)
        if result is not None:
            self.timings_s["dagap"].append(result.timing_s["dagap"])
            self.timings_s["cfs"].append(result.timing_s["cfs"])
            self.timings_s["plan_total"].append(
                self.timings_s["uncertainty"][-1] + self.planning.timings_s["plan"][-1]
            )
            self.safety_core.offer(wire_plan(result.plan))

        cmd = self.safety_core.step(now, odom, tracks)
        self.timings_s["ssa"].append(self.safety_core.timings_s["ssa"][-1])
        self.step_index += 1
        return cmd
