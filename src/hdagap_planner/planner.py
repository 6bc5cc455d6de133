"""The H-DAGap local planner: DAGap candidates, CFS optimisation and scoring (paper sections 2-4).

Ablation modes (paper table II; SSA is the safety layer's, not the planner's):

* ``sgap``: static gaps of the current tracks only (no prediction, no uncertainty), no CFS;
* ``dagap``: dynamic gap analysis with robust safe distances, no CFS;
* ``dagap_cfs`` and ``full``: DAGap followed by CFS on the top candidates.

Scoring. The paper prints ``J = D(target, x[N]) - ||s - s_r||^2_Qr - ||s||^2_Qs`` and keeps the
largest; a distance to the target must *reward* being closer, so we use
``J = -D(target, x[N]) - ||s - s_r||^2_Qr - ||s||^2_Qs - w * violation`` (higher is better), with
``D`` the distance between the absolute target and the absolute end point (the authors' code mixes
an absolute goal with a robot-relative end point). ``violation`` is the largest shortfall of the
optimised trajectory below the safe distances, which is zero unless CFS had to use its slack.
The straight line's score has no reference term (below).

The straight line. The paper returns only trajectories whose gaps are still open at the end of
the horizon. Gaps are seen from the plan origin, so an agent crossing the bearing anywhere along
it closes a gap, even one the trajectory has long passed or will not reach within the horizon;
in a dense crowd (``paper-100``) no gap stays open through the horizon in a quarter of the
plans, the gaps that do are mostly sideways, and the robot follows them: it drove at 85-95 % of
its top speed and took two and a half times as long as the straight line would.
``straight_line`` adds the constant-speed straight line to the goal to the candidates, in the
modes with CFS: CFS bends it around the predicted agents and the score weighs it with the rest,
so it wins only where it ends nearer the goal than the gaps do by more than what its remaining
safe-distance violation costs. It ends nearest the goal in nearly every plan, so with the
default ``n_optimised`` of two CFS optimises it and the gap trajectory that ends nearest.
``"closed"`` adds it only to plans in which no gap stays open (the closed-gap trajectories are
then the other candidates); ``"always"`` to every plan; ``"never"`` is the paper's planner.

Room to escape (``escape_room_weight > 0``; off by default). A candidate can be clear of every
agent through the horizon and end where converging agents leave no way out, which the paper
names as its remaining failure and proposes to detect. Each optimised candidate then also loses
``escape_room_weight * max(0, escape_room_m - room)``, with ``room`` the
:func:`~hdagap_planner.trap.escape_room` of its end point over ``escape_room_s`` (the agents at
the velocities the plan predicts them with). Measured at ``paper-100`` over 800 episodes it is
not shown to help (83.8 % success against 82.2 %, p = 0.16; docs/experiments.md), so it stays off.

The line's score leaves out the reference term ``||s - s_r||^2_Qr``. For a DAGap trajectory
that term is what CFS had to change in a reference that already keeps clear of the agents, and it
is nearly zero. The straight line is no such reference: it runs through whatever agents stand
on it, and CFS's distance from it measures how many do, not how good the bent trajectory is.
Counted, it outweighed everything else: in a slow ``paper-100`` episode a gap trajectory beat
the line in 488 of 699 plans, moving away from the goal, and in those plans the line's median
reference cost was 0.41 against the 0.03 m by which it ended nearer the goal. The violation
term still counts what CFS could not resolve, and the smoothness term is counted as for every
candidate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from hdagap_msgs_py.types import FloatArray, Plan, SafeDistances, track_columns
from hdagap_msgs_py.validation import NON_NEGATIVE, POSITIVE, Bound, at_least, one_of, require
from hdagap_planner.cfs import CFSOptimizer, CFSParams, max_violation
from hdagap_planner.dagap import DAGapParams, GapTrajectory, synthesize_trajectories
from hdagap_planner.gaps import Gap, GapParams
from hdagap_planner.trap import escape_room

MODES = ("sgap", "dagap", "dagap_cfs", "full")
STRAIGHT_LINE_CANDIDATES = ("never", "closed", "always")
"""Values of :attr:`PlannerParams.straight_line`."""


@dataclass(frozen=True)
class PlannerParams:
    """Planner parameters (defaults: the paper scenario, authors' values where they exist).

    Attributes:
        mode: one of ``MODES``.
        horizon_steps: N, the planning horizon in steps (30 in the authors' code).
        dt_s: step of the plan (the control step, 0.1 s).
        v_max_mps: robot's maximum speed.
        plan_speed_fraction: candidate trajectories advance at this fraction of ``v_max`` so the
            tracking controller has authority left to correct errors.
        r_ins_m: inflated radius without uncertainty (SGap; tracks with no safe distance).
        consider_range_m: tracks farther than this from the plan origin are ignored.
        n_optimised: candidates optimised by CFS (top by end-point distance to the target).
        violation_weight: score penalty per metre of safe-distance violation.
        straight_line: when the straight line to the goal joins the candidates (modes with CFS
            only): ``"closed"``, in plans where no gap is open at the end of the horizon;
            ``"always"``; or ``"never"`` (see the module docstring).
        escape_room_weight: score penalty per metre by which the room to escape after a
            candidate's end falls short of ``escape_room_m``; 0 (the default) leaves it out
            (see the module docstring).
        escape_room_m: the closest approach that counts as room enough, m (a centre distance,
            like the SSA's ``d_min``).
        escape_room_s: how far after the plan's end the room is predicted, s.
    """

    mode: str = "full"
    horizon_steps: int = 30
    dt_s: float = 0.1
    v_max_mps: float = 0.02
    plan_speed_fraction: float = 0.95
    r_ins_m: float = 0.06
    consider_range_m: float = 0.4
    n_optimised: int = 2
    violation_weight: float = 10.0
    straight_line: str = "always"
    escape_room_weight: float = 0.0
    escape_room_m: float = 0.1
    escape_room_s: float = 5.0
    gap: GapParams = field(default_factory=GapParams)
    dagap: DAGapParams = field(default_factory=DAGapParams)
    cfs: CFSParams = field(default_factory=CFSParams)

    def __post_init__(self) -> None:
        require(
            self,
            "planner",
            mode=one_of(*MODES),
            straight_line=one_of(*STRAIGHT_LINE_CANDIDATES),
            horizon_steps=at_least(1),
            dt_s=POSITIVE,
            v_max_mps=POSITIVE,
            plan_speed_fraction=Bound("in (0, 1]", lambda v: 0 < v <= 1),
            r_ins_m=NON_NEGATIVE,
            consider_range_m=POSITIVE,
            n_optimised=at_least(1),
            violation_weight=NON_NEGATIVE,
            escape_room_weight=NON_NEGATIVE,
            escape_room_m=NON_NEGATIVE,
            escape_room_s=POSITIVE,
        )

    @property
    def step_m(self) -> float:
        return self.plan_speed_fraction * self.v_max_mps * self.dt_s

    @property
    def uses_cfs(self) -> bool:
        return self.mode in ("dagap_cfs", "full")


@dataclass
class PlanResult:
    """A plan with everything that explains it (for markers, tests and the benchmark)."""

    plan: Plan
    gaps: list[Gap]
    candidates: list[FloatArray]
    chosen: FloatArray
    reference: FloatArray
    score: float
    straight_line: bool
    no_open_gap: bool
    cfs_failed: bool
    timing_s: dict[str, float]


class HDAGapPlanner:
    """Plans a time-parameterised path from tracks, safe distances and the goal."""

    def __init__(self, params: PlannerParams) -> None:
        self.params = params
        self._cfs = CFSOptimizer(
            params.horizon_steps,
            CFSParams(**{**params.cfs.__dict__, "reach_m": params.v_max_mps * params.dt_s}),
        )

    def predict_agents(
        self,
        origin_xy_m: FloatArray,
        start_time_s: float,
        tracks: np.ndarray,
        tracks_stamp_s: float,
        safe: SafeDistances | None,
    ) -> tuple[FloatArray, FloatArray]:
        """Predicted centres ``(N+1, m, 2)`` and inflated radii ``(N+1, m)`` of nearby tracks."""
        p = self.params
        n = p.horizon_steps
        xy, vel = track_columns(tracks)
        offset_s = start_time_s - tracks_stamp_s
        # A track whose state is not finite says nowhere in particular: it is left out.
        finite = np.all(np.isfinite(xy), axis=1) & np.all(np.isfinite(vel), axis=1)
        xy, vel = np.where(finite[:, None], xy, np.inf), np.where(finite[:, None], vel, 0.0)
        near = finite & (np.hypot(*(xy + vel * offset_s - origin_xy_m).T) < p.consider_range_m)
        xy, vel, ids = xy[near], vel[near], tracks["id"][near]
        if p.mode == "sgap":
            centers = np.broadcast_to(xy, (n + 1, len(xy), 2)).copy()
            return centers, np.full((n + 1, len(xy)), p.r_ins_m)
        times = offset_s + p.dt_s * np.arange(n + 1)
        centers = xy[None, :, :] + times[:, None, None] * vel[None, :, :]
        radii = np.full((n + 1, len(xy)), p.r_ins_m)
        if safe is not None and len(safe.track_ids) and len(ids):
            offset_steps = max(0, round((start_time_s - safe.stamp_s) / safe.dt_s))
            cols = np.minimum(offset_steps + np.arange(n + 1), safe.d_safe_m.shape[1] - 1)
            row_of = {int(t): r for r, t in enumerate(safe.track_ids)}
            for j, tid in enumerate(ids):
                r = row_of.get(int(tid))
                if r is not None:
                    radii[:, j] = safe.d_safe_m[r, cols]
        return centers, radii

    def straight_line(self, origin_xy_m: FloatArray, goal_xy_m: FloatArray) -> FloatArray:
        """Constant-speed straight line to the goal, stopping there."""
        to_goal = np.asarray(goal_xy_m) - origin_xy_m
        dist = float(np.hypot(*to_goal))
        unit = to_goal / dist if dist > 0 else np.zeros(2)
        s = np.minimum(self.params.step_m * np.arange(self.params.horizon_steps + 1), dist)
        return origin_xy_m + s[:, None] * unit

    def room_shortfall_cost(self, end_xy_m: FloatArray, centers: FloatArray) -> float:
        """``escape_room_weight * max(0, escape_room_m - room)`` of a candidate ending at
        ``end_xy_m``, with the agents predicted as ``centers`` ((N+1, m, 2), constant velocity;
        see the module docstring); 0 when the weight is."""
        p = self.params
        if p.escape_room_weight == 0.0:
            return 0.0
        vel = (centers[-1] - centers[-2]) / p.dt_s  # horizon_steps >= 1: two rows at least
        room = escape_room(
            end_xy_m, centers[-1], vel, v_max_mps=p.v_max_mps, horizon_s=p.escape_room_s
        )
        return p.escape_room_weight * max(0.0, p.escape_room_m - room)

    def plan(
        self,
        start_xy_m: FloatArray,
        start_time_s: float,
        tracks: np.ndarray,
        tracks_stamp_s: float,
        safe: SafeDistances | None,
        goal_xy_m: FloatArray,
    ) -> PlanResult:
        """Plan from ``start_xy_m`` at ``start_time_s`` (the plan's first waypoint and stamp)."""
        p = self.params
        origin = np.asarray(start_xy_m, dtype=float)
        goal = np.asarray(goal_xy_m, dtype=float)
        t0 = time.perf_counter()
        centers, radii = self.predict_agents(origin, start_time_s, tracks, tracks_stamp_s, safe)
        trajectories: list[GapTrajectory] = []
        straight = centers.shape[1] <= 1
        if not straight:
            trajectories = synthesize_trajectories(
                origin, goal, centers, radii, p.gap, p.dagap, dynamic=p.mode != "sgap"
            )
        open_trajs = [t for t in trajectories if t.is_open]
        no_open_gap = not straight and not open_trajs
        pool = open_trajs or trajectories
        candidates = [t.as_array(p.horizon_steps) for t in pool]
        line_joins = p.straight_line == "always" or (no_open_gap and p.straight_line == "closed")
        line_index = None
        if not pool or (line_joins and p.uses_cfs):
            line_index = len(candidates)
            candidates.append(self.straight_line(origin, goal))
        t1 = time.perf_counter()

        end_dist = [float(np.hypot(*(c[-1] - goal))) for c in candidates]
        order = np.argsort(end_dist)[: max(1, p.n_optimised)]
        best_score, best, best_ref, cfs_failed = (
            -np.inf,
            candidates[order[0]],
            candidates[order[0]],
            False,
        )
        for k in order:
            ref = candidates[k]
            traj, ref_cost, smooth_cost = ref, 0.0, 0.0
            if p.uses_cfs:
                res = self._cfs.optimize(ref, centers, radii)
                cfs_failed |= not res.solved
                if res.solved:
                    traj, ref_cost, smooth_cost = (
                        res.positions_m,
                        res.reference_cost,
                        res.smoothness_cost,
                    )
            if k == line_index:
                ref_cost = 0.0  # not a DAGap reference (see the module docstring)
            score = (
                -float(np.hypot(*(traj[-1] - goal)))
                - ref_cost
                - smooth_cost
                - p.violation_weight * max_violation(traj, centers, radii)
                - self.room_shortfall_cost(traj[-1], centers)
            )
            if score > best_score:
                best_score, best, best_ref = score, traj, ref
        t2 = time.perf_counter()

        gaps = [t.gap_history[0] for t in trajectories if t.born_step == 0]
        return PlanResult(
            plan=Plan(stamp_s=start_time_s, dt_s=p.dt_s, positions_m=best),
            gaps=gaps,
            candidates=candidates,
            chosen=best,
            reference=best_ref,
            score=best_score,
            straight_line=straight,
            no_open_gap=no_open_gap,
            cfs_failed=cfs_failed,
            timing_s={"dagap": t1 - t0, "cfs": t2 - t1},
        )
