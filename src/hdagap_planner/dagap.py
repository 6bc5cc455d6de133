"""Dynamic agent gap analysis, DAGap (paper section 3, algorithm 1), and its static ablation SGap.

Agents are predicted over the horizon; at every step ``i`` the inflated egocircle of the predicted
agents is rebuilt around the plan origin and its gaps are re-detected. Every open trajectory
advances one step per horizon step along a potential field towards its gap's local goal
(attraction to the gap goal, repulsion from nearby inflated agents, as in Potential Gap). Gaps are
followed from step to step by angular overlap:

* a trajectory whose gap no longer overlaps any detected gap is *closed* and stops updating;
* a detected gap that no open trajectory claims is *born*: it gets a new trajectory split from the
  open trajectory whose gap is angularly nearest.

Only trajectories whose gaps are still open at the end are returned as candidates. SGap is the
same with step 0 only: agents frozen at their current positions, gaps never re-detected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hdagap_msgs_py.types import FloatArray
from hdagap_msgs_py.validation import NON_NEGATIVE, POSITIVE, at_least, require
from hdagap_planner.egocircle import inflated_egocircle
from hdagap_planner.gaps import Gap, GapParams, detect_gaps


@dataclass(frozen=True)
class DAGapParams:
    """Trajectory synthesis parameters.

    Attributes:
        step_m: distance advanced per horizon step (plan speed times dt).
        repulsion_range_m: clearance from an inflated agent below which it repels.
        repulsion_gain: weight of the repulsion relative to the unit attraction.
        max_trajectories: cap on trajectories alive at once (births beyond it are dropped).
    """

    step_m: float = 0.0019
    repulsion_range_m: float = 0.04
    repulsion_gain: float = 1.5
    max_trajectories: int = 12

    def __post_init__(self) -> None:
        require(
            self,
            "DAGap",
            step_m=POSITIVE,
            repulsion_range_m=NON_NEGATIVE,
            repulsion_gain=NON_NEGATIVE,
            max_trajectories=at_least(1),
        )


@dataclass
class GapTrajectory:
    """A trajectory following one gap through the horizon."""

    points: list[FloatArray]
    gap: Gap
    is_open: bool = True
    born_step: int = 0
    closed_step: int | None = None
    gap_history: list[Gap] = field(default_factory=list)

    def as_array(self, horizon_steps: int) -> FloatArray:
        """Points ``(N+1, 2)``; a closed trajectory holds its last point."""
        pts = np.array(self.points)
        if len(pts) < horizon_steps + 1:
            pts = np.vstack([pts, np.repeat(pts[-1:], horizon_steps + 1 - len(pts), axis=0)])
        return pts


def potential_field_step(
    positions: FloatArray,
    goals: FloatArray,
    centers: FloatArray,
    radii: FloatArray,
    params: DAGapParams,
) -> FloatArray:
    """Advance every position ``(T, 2)`` one step towards its goal ``(T, 2)``, around agents."""
    to_goal = goals - positions
    dist_goal = np.hypot(to_goal[:, 0], to_goal[:, 1])
    direction = to_goal / np.maximum(dist_goal, 1e-12)[:, None]
    if len(centers):
        rel = positions[:, None, :] - centers[None, :, :]
        dist = np.hypot(rel[..., 0], rel[..., 1])
        clearance = dist - radii[None, :]
        weight = params.repulsion_gain * np.clip(
            1.0 - clearance / params.repulsion_range_m, 0.0, None
        )
        direction = direction + np.einsum("tm,tmk->tk", weight / np.maximum(dist, 1e-12), rel)
    norm = np.hypot(direction[:, 0], direction[:, 1])
    step = np.minimum(params.step_m, dist_goal)
    return positions + direction / np.maximum(norm, 1e-12)[:, None] * step[:, None]


def _angular_distance(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2.0 * math.pi))


def synthesize_trajectories(
    origin_xy_m: FloatArray,
    goal_xy_m: FloatArray,
    centers_xy_m: FloatArray,
    radii_m: FloatArray,
    gap_params: GapParams,
    params: DAGapParams,
    *,
    dynamic: bool = True,
) -> list[GapTrajectory]:
    """Run DAGap (``dynamic=True``) or SGap over the horizon.

    Args:
        origin_xy_m: plan origin (robot position at the plan's first step).
        goal_xy_m: the navigation goal.
        centers_xy_m: predicted agent centres ``(N+1, m, 2)`` (SGap uses step 0 only).
        radii_m: inflated radii (robust safe distances) ``(N+1, m)``.
        gap_params: gap detection parameters.
        params: synthesis parameters.
        dynamic: re-detect gaps at every step (DAGap) or keep step 0's (SGap).

    Returns:
        All trajectories, open and closed; ``is_open`` marks the candidates.
    """
    origin = np.asarray(origin_xy_m, dtype=float)
    goal = np.asarray(goal_xy_m, dtype=float)
    horizon = centers_xy_m.shape[0] - 1
    # Every step's view from the origin at once (one vectorised call instead of one a step).
    egos = inflated_egocircle(origin, centers_xy_m, radii_m) if dynamic else None
    trajectories = [
        GapTrajectory(points=[origin], gap=g, gap_history=[g])
        for g in detect_gaps(
            origin,
            centers_xy_m[0],
            radii_m[0],
            goal,
            gap_params,
            ego=None if egos is None else egos[0],
        )
    ]
    for i in range(1, horizon + 1):
        step_idx = i if dynamic else 0
        if egos is not None:
            _follow_gaps(
                trajectories,
                detect_gaps(origin, centers_xy_m[i], radii_m[i], goal, gap_params, ego=egos[i]),
                i,
                params.max_trajectories,
            )
        alive = [t for t in trajectories if t.is_open]
        if not alive:
            break
        moved = potential_field_step(
            np.array([t.points[-1] for t in alive]),
            np.array([t.gap.goal_xy_m for t in alive]),
            centers_xy_m[step_idx],
            radii_m[step_idx],
            params,
        )
        for t, p in zip(alive, moved, strict=True):
            t.points.append(p)
    return trajectories


def _follow_gaps(
    trajectories: list[GapTrajectory], gaps: list[Gap], step: int, max_trajectories: int
) -> None:
    """Associate re-detected gaps with open trajectories; close and split (algorithm 1)."""
    claimed: set[int] = set()
    alive = [t for t in trajectories if t.is_open]
    for t in alive:
        overlaps = [t.gap.overlap_rad(g) for g in gaps]
        best = int(np.argmax(overlaps)) if overlaps else -1
        if best < 0 or overlaps[best] <= 0.0:
            t.is_open = False
            t.closed_step = step
            continue
        t.gap = gaps[best]
        t.gap_history.append(t.gap)
        claimed.add(best)
    parents = [t for t in trajectories if t.is_open] or alive
    for k, g in enumerate(gaps):
        if k in claimed or not parents or len(trajectories) >= max_trajectories:
            continue
        parent = min(parents, key=lambda t: _angular_distance(t.gap.mid_rad, g.mid_rad))
        trajectories.append(
            GapTrajectory(points=list(parent.points), gap=g, born_step=step, gap_history=[g])
        )
