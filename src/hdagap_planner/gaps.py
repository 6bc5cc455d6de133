"""Inflated agent gap detection (paper section 2).

Seen from the robot point, every inflated agent circle blocks an interval of bearings. The union
of those intervals leaves free bearing intervals; a free interval bounded by the left tangent
point of one agent and the right tangent point of the next is a *gap*. A gap is kept when

(a) its end points are more than ``min_width_m`` apart (the paper's range-difference test, taken
    as the Euclidean distance between the two tangent points; the paper's ``2 * r_ins`` counts the
    inflation twice, since the tangent points already lie on the inflated circles and the robot is
    a point there, and rejects gaps passable with room to spare, so the default is 2 cm: enough
    to discard slivers), and
(b) its angular width exceeds the user threshold ``theta_thre``.

A free span of at least ``virtual_span_min_rad`` (180 degrees in the paper) is split into passable
gaps by static virtual agents placed evenly, about every 90 degrees, at ``virtual_range_m``.
Every bearing inside a gap is free of every inflated circle along its whole ray, so a gap goal
anywhere on such a ray is collision free at that instant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hdagap_msgs_py.types import FloatArray
from hdagap_msgs_py.validation import NON_NEGATIVE, POSITIVE, require
from hdagap_planner.egocircle import InflatedEgocircle, inflated_egocircle

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class GapParams:
    """Gap detection parameters (defaults: the authors' values for the paper scenario)."""

    angle_threshold_rad: float = math.radians(30.0)
    min_width_m: float = 0.02
    virtual_span_min_rad: float = math.pi
    virtual_spacing_rad: float = math.pi / 2
    virtual_range_m: float = 0.2
    virtual_radius_m: float = 0.06
    goal_margin_rad: float = math.radians(10.0)
    gap_goal_range_m: float = 0.2

    def __post_init__(self) -> None:
        require(
            self,
            "gap",
            angle_threshold_rad=POSITIVE,
            min_width_m=NON_NEGATIVE,
            virtual_span_min_rad=NON_NEGATIVE,
            virtual_spacing_rad=POSITIVE,
            virtual_range_m=POSITIVE,
            virtual_radius_m=NON_NEGATIVE,
            goal_margin_rad=NON_NEGATIVE,
            gap_goal_range_m=POSITIVE,
        )


@dataclass(frozen=True)
class Gap:
    """A free bearing interval ``[start_rad, end_rad]`` (counter-clockwise, ``end > start``).

    ``start_xy_m`` is the left tangent point of the agent on the clockwise side, ``end_xy_m`` the
    right tangent point of the agent on the counter-clockwise side. ``goal_xy_m`` is the local gap
    goal: the goal's bearing clamped into the gap, at ``min(goal distance, gap_goal_range_m)``.
    """

    start_rad: float
    end_rad: float
    start_xy_m: FloatArray
    end_xy_m: FloatArray
    goal_xy_m: FloatArray

    @property
    def width_rad(self) -> float:
        return self.end_rad - self.start_rad

    @property
    def mid_rad(self) -> float:
        return 0.5 * (self.start_rad + self.end_rad)

    def overlap_rad(self, other: Gap) -> float:
        """Angular overlap with another gap, allowing for the 2*pi wrap."""
        best = 0.0
        for shift in (-TWO_PI, 0.0, TWO_PI):
            lo = max(self.start_rad, other.start_rad + shift)
            hi = min(self.end_rad, other.end_rad + shift)
            best = max(best, hi - lo)
        return best


def free_intervals(ego: InflatedEgocircle) -> list[tuple[float, float, int, int]]:
    """Complement of the union of the circles' bearing intervals.

    Returns ``(start, end, i_start, i_end)`` per free interval, ``end > start`` (unwrapped), where
    ``i_start`` is the circle whose left edge opens the interval and ``i_end`` the circle whose
    right edge closes it. An empty list means every bearing is blocked (or there are no circles:
    callers handle that case, which is all free).
    """
    m = len(ego.bearing_rad)
    if m == 0:
        return []
    starts = np.mod(ego.right_rad, TWO_PI)
    ends = starts + 2.0 * ego.half_width_rad
    order = np.argsort(starts)
    # Sweep the sorted intervals into blocks; each block remembers which circles bound it.
    # (Python floats: indexing numpy arrays element by element costs more than the sweep.)
    blocks: list[list[float]] = []  # [start, end, i_start, i_end]
    for i, s, e in zip(order.tolist(), starts[order].tolist(), ends[order].tolist(), strict=True):
        if blocks and s <= blocks[-1][1]:
            if e > blocks[-1][1]:
                blocks[-1][1] = e
                blocks[-1][3] = i
        else:
            blocks.append([s, e, i, i])
    # A block running past 2*pi wraps onto the first blocks.
    while len(blocks) > 1 and blocks[-1][1] - TWO_PI >= blocks[0][0]:
        first = blocks.pop(0)
        if first[1] + TWO_PI > blocks[-1][1]:
            blocks[-1][1] = first[1] + TWO_PI
            blocks[-1][3] = first[3]
    if blocks[-1][1] - blocks[0][0] >= TWO_PI:
        return []
    free = []
    for k, block in enumerate(blocks):
        nxt = blocks[(k + 1) % len(blocks)]
        nxt_start = nxt[0] + (TWO_PI if k + 1 == len(blocks) else 0.0)
        free.append((block[1], nxt_start, int(block[3]), int(nxt[2])))
    return free


def _virtual_agents(
    free: list[tuple[float, float, int, int]], origin: FloatArray, params: GapParams
) -> FloatArray:
    """Centres of static virtual agents splitting wide free spans evenly."""
    centres = []
    for start, end, _, _ in free:
        width = end - start
        if width < params.virtual_span_min_rad:
            continue
        pieces = max(2, round(width / params.virtual_spacing_rad))
        for k in range(1, pieces):
            bearing = start + width * k / pieces
            centres.append(
                origin + params.virtual_range_m * np.array([math.cos(bearing), math.sin(bearing)])
            )
    return np.array(centres).reshape(-1, 2)


def _wrap_near(angle: float, reference: float) -> float:
    """``angle`` shifted by multiples of 2*pi to lie within pi of ``reference``."""
    return reference + math.remainder(angle - reference, TWO_PI)


def detect_gaps(
    origin_xy_m: FloatArray,
    centers_xy_m: FloatArray,
    radii_m: FloatArray,
    goal_xy_m: FloatArray,
    params: GapParams,
    *,
    ego: InflatedEgocircle | None = None,
) -> list[Gap]:
    """Detect the passable gaps around ``origin`` among inflated circles (real and virtual).

    With no circle at all there is nothing to pass between: the caller plans straight to the goal.

    Args:
        ego: the circles' :func:`inflated_egocircle` from ``origin``, if the caller has it
            (e.g. for every step of a horizon, computed at once); computed here otherwise.
    """
    origin = np.asarray(origin_xy_m, dtype=float)
    centers = np.asarray(centers_xy_m, dtype=float).reshape(-1, 2)
    if len(centers) == 0:
        return []
    if ego is None:
        radii = np.broadcast_to(np.asarray(radii_m, dtype=float), (len(centers),))
        ego = inflated_egocircle(origin, centers, radii)
    virtual = _virtual_agents(free_intervals(ego), origin, params)
    if len(virtual):
        ego = ego.joined(inflated_egocircle(origin, virtual, params.virtual_radius_m))

    goal = np.asarray(goal_xy_m, dtype=float)
    to_goal = goal - origin
    goal_bearing = math.atan2(to_goal[1], to_goal[0])
    goal_range = min(float(np.hypot(*to_goal)), params.gap_goal_range_m)
    ox, oy = origin.tolist()
    left, right, tangent = ego.left_rad, ego.right_rad, ego.tangent_range_m

    gaps = []
    for start, end, i_start, i_end in free_intervals(ego):
        if end - start <= params.angle_threshold_rad:
            continue
        # In Python floats: the same arithmetic as numpy's on two-vectors, at a fraction of the
        # cost.
        t_start, a_start = float(tangent[i_start]), float(left[i_start])
        t_end, a_end = float(tangent[i_end]), float(right[i_end])
        sx, sy = ox + t_start * math.cos(a_start), oy + t_start * math.sin(a_start)
        ex, ey = ox + t_end * math.cos(a_end), oy + t_end * math.sin(a_end)
        if np.hypot(ex - sx, ey - sy) <= params.min_width_m:
            continue
        margin = min(params.goal_margin_rad, 0.5 * (end - start))
        bearing = min(
            max(_wrap_near(goal_bearing, 0.5 * (start + end)), start + margin), end - margin
        )
        gaps.append(
            Gap(
                start_rad=start,
                end_rad=end,
                start_xy_m=np.array([sx, sy]),
                end_xy_m=np.array([ex, ey]),
                goal_xy_m=np.array(
                    [ox + goal_range * math.cos(bearing), oy + goal_range * math.sin(bearing)]
                ),
            )
        )
    return gaps
