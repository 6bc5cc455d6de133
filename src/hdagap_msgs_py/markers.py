"""What the robot thinks, as marker descriptions: pure numpy and dataclasses, no ROS types.

The planner node draws, once per plan (not per control step), on ``/hdagap/markers``:

========================  ==========  ===========================================================
namespace                 id          what
========================  ==========  ===========================================================
``gaps``                  gap index   rays from the plan origin to the two end points of a gap
``candidates``            index       the DAGap candidate trajectories
``plan``                  0           the chosen (CFS-optimised) trajectory
``tracks``                track id    a disc of the track's radius
``track_covariance``      track id    the 95 % position confidence ellipse
``track_velocity``        track id    an arrow to where the track will be at the horizon's end
``safe_distance``         track id    a ring of the robust safe distance (horizon step 0)
``goal``                  0           the goal
========================  ==========  ===========================================================

Ids are stable (a track keeps its id's markers), and :class:`MarkerBoard` turns each new set into
the markers to add or replace plus the ``(namespace, id)`` pairs that disappeared since the last
set, which the node sends as ``DELETE`` actions. (A per-namespace ``DELETEALL`` would do too, but
RViz applies it to every marker of the topic, whatever its namespace.)
:func:`hdagap_msgs_py.codecs.encode_markers` makes the ``visualization_msgs/MarkerArray``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.stats import chi2

from hdagap_msgs_py.types import FloatArray, SafeDistances

ELLIPSE_PROBABILITY = 0.95
"""Probability mass inside the drawn track covariance ellipses."""

RING_VERTICES = 48
"""Vertices of a safe-distance ring (a closed line strip)."""

MarkerKind = Literal["line_strip", "line_list", "disc", "arrow"]
MarkerKey = tuple[str, int]

Rgba = tuple[float, float, float, float]
GAP_RGBA: Rgba = (0.3, 1.0, 0.3, 0.8)
CANDIDATE_RGBA: Rgba = (1.0, 1.0, 1.0, 0.6)
PLAN_RGBA: Rgba = (1.0, 0.2, 0.8, 1.0)
TRACK_RGBA: Rgba = (0.2, 0.6, 1.0, 0.5)
COVARIANCE_RGBA: Rgba = (1.0, 0.8, 0.2, 0.6)
VELOCITY_RGBA: Rgba = (0.2, 0.6, 1.0, 1.0)
SAFE_DISTANCE_RGBA: Rgba = (1.0, 0.3, 0.3, 0.8)
GOAL_RGBA: Rgba = (0.1, 0.9, 0.1, 0.9)

LINE_WIDTH_M = 0.001
PLAN_WIDTH_M = 0.003
GOAL_DIAMETER_M = 0.03


@dataclass(frozen=True)
class MarkerSpec:
    """One marker in the ``odom`` plane.

    Attributes:
        ns: namespace (what it shows).
        id: stable within the namespace (a track id, an index).
        kind: ``line_strip`` / ``line_list`` (``points_xy_m`` are its vertices), ``disc`` (a flat
            ellipse centred on the single point), ``arrow`` (from the first point to the second).
        points_xy_m: ``(k, 2)`` points, m.
        scale_m: line width; a disc's full axes (diameters) along its own x and y; an arrow's
            shaft and head diameters.
        angle_rad: a disc's orientation (its x axis from ``odom`` x).
        rgba: colour and opacity in [0, 1].
    """

    ns: str
    id: int
    kind: MarkerKind
    points_xy_m: FloatArray
    scale_m: tuple[float, float]
    rgba: Rgba
    angle_rad: float = 0.0

    @property
    def key(self) -> MarkerKey:
        return (self.ns, self.id)


def covariance_ellipse(
    cov_xy: FloatArray, probability: float = ELLIPSE_PROBABILITY
) -> tuple[tuple[float, float], float]:
    """Semi-axes (major, minor, m) and orientation (rad) of a 2-D Gaussian's confidence ellipse.

    The ellipse ``d^T C^-1 d = chi2.ppf(p, 2)`` holds probability ``p``; along each eigenvector
    of ``C`` its semi-axis is ``sqrt(chi2.ppf(p, 2) * eigenvalue)``.
    """
    lam, vec = np.linalg.eigh(0.5 * (cov_xy + cov_xy.T))
    axes = np.sqrt(chi2.ppf(probability, 2) * np.maximum(lam, 0.0))
    return (float(axes[1]), float(axes[0])), math.atan2(vec[1, 1], vec[0, 1])


def _point(xy: Iterable[float]) -> FloatArray:
    return np.asarray(list(xy), dtype=float).reshape(1, 2)


def track_markers(tracks: np.ndarray, velocity_horizon_s: float) -> list[MarkerSpec]:
    """Per track: its disc, its 95 % position ellipse and its velocity arrow.

    Args:
        tracks: a :data:`~hdagap_msgs_py.types.TRACK_DTYPE` table.
        velocity_horizon_s: the arrow ends where the track will be after this time.
    """
    markers = []
    for row in tracks:
        tid = int(row["id"])
        center = np.array([row["x"], row["y"]], dtype=float)
        diameter = 2.0 * float(row["radius"])
        markers.append(
            MarkerSpec("tracks", tid, "disc", center[None], (diameter, diameter), TRACK_RGBA)
        )
        (a, b), angle = covariance_ellipse(np.asarray(row["cov"])[:2, :2])
        markers.append(
            MarkerSpec(
                "track_covariance",
                tid,
                "disc",
                center[None],
                (2 * a, 2 * b),
                COVARIANCE_RGBA,
                angle,
            )
        )
        tip = center + velocity_horizon_s * np.array([row["vx"], row["vy"]], dtype=float)
        markers.append(
            MarkerSpec(
                "track_velocity",
                tid,
                "arrow",
                np.vstack([center, tip]),
                (LINE_WIDTH_M, 3 * LINE_WIDTH_M),
                VELOCITY_RGBA,
            )
        )
    return markers


def ring(center_xy_m: FloatArray, radius_m: float, vertices: int = RING_VERTICES) -> FloatArray:
    """A closed polygon ``(vertices + 1, 2)`` approximating a circle."""
    theta = np.linspace(0.0, 2 * math.pi, vertices + 1)
    return np.asarray(center_xy_m, float) + radius_m * np.column_stack(
        [np.cos(theta), np.sin(theta)]
    )


def safe_distance_markers(tracks: np.ndarray, safe: SafeDistances | None) -> list[MarkerSpec]:
    """A ring of radius ``d_safe`` (horizon step 0) around each track that has one."""
    if safe is None or not len(safe.track_ids) or not len(tracks):
        return []
    row_of = {int(t): r for r, t in enumerate(tracks["id"])}
    markers = []
    for tid, d in zip(safe.track_ids, safe.d_safe_m[:, 0], strict=True):
        r = row_of.get(int(tid))
        if r is not None:
            center = np.array([tracks["x"][r], tracks["y"][r]], dtype=float)
            markers.append(
                MarkerSpec(
                    "safe_distance",
                    int(tid),
                    "line_strip",
                    ring(center, float(d)),
                    (LINE_WIDTH_M, 0.0),
                    SAFE_DISTANCE_RGBA,
                )
            )
    return markers


def plan_markers(
    origin_xy_m: FloatArray,
    gaps: Sequence[tuple[FloatArray, FloatArray]],
    candidates: Sequence[FloatArray],
    chosen: FloatArray,
) -> list[MarkerSpec]:
    """Gaps (rays from the plan origin to both end points), candidates and the chosen plan.

    Args:
        origin_xy_m: the plan's first waypoint (where the gaps are seen from).
        gaps: ``(start_xy, end_xy)`` end points of each gap, in ``odom``.
        candidates: DAGap trajectories ``(N+1, 2)``.
        chosen: the planned trajectory ``(N+1, 2)``.
    """
    origin = np.asarray(origin_xy_m, dtype=float)
    markers = [
        MarkerSpec(
            "gaps",
            i,
            "line_list",
            np.vstack([origin, start, origin, end]),
            (LINE_WIDTH_M, 0.0),
            GAP_RGBA,
        )
        for i, (start, end) in enumerate(gaps)
    ]
    markers += [
        MarkerSpec(
            "candidates", i, "line_strip", np.asarray(c, float), (LINE_WIDTH_M, 0.0), CANDIDATE_RGBA
        )
        for i, c in enumerate(candidates)
    ]
    markers.append(
        MarkerSpec(
            "plan", 0, "line_strip", np.asarray(chosen, float), (PLAN_WIDTH_M, 0.0), PLAN_RGBA
        )
    )
    return markers


def goal_marker(goal_xy_m: Iterable[float]) -> MarkerSpec:
    return MarkerSpec(
        "goal", 0, "disc", _point(goal_xy_m), (GOAL_DIAMETER_M, GOAL_DIAMETER_M), GOAL_RGBA
    )


def robot_view(
    origin_xy_m: FloatArray,
    gaps: Sequence[tuple[FloatArray, FloatArray]],
    candidates: Sequence[FloatArray],
    chosen: FloatArray,
    tracks: np.ndarray,
    safe: SafeDistances | None,
    goal_xy_m: Iterable[float],
    velocity_horizon_s: float,
) -> list[MarkerSpec]:
    """Everything one plan was made from and chose: see the module's table."""
    return [
        *plan_markers(origin_xy_m, gaps, candidates, chosen),
        *track_markers(tracks, velocity_horizon_s),
        *safe_distance_markers(tracks, safe),
        goal_marker(goal_xy_m),
    ]


class MarkerBoard:
    """The markers on display: each new set replaces the last, and what vanished is deleted."""

    def __init__(self) -> None:
        self.shown: set[MarkerKey] = set()

    def update(self, markers: Sequence[MarkerSpec]) -> tuple[list[MarkerSpec], list[MarkerKey]]:
        """The markers to add (or replace) and the keys to delete, in a stable order.

        Raises:
            ValueError: two markers share a ``(namespace, id)``.
        """
        keys = [m.key for m in markers]
        if len(set(keys)) != len(keys):
            duplicated = sorted({k for k in keys if keys.count(k) > 1})
            raise ValueError(f"duplicate marker keys {duplicated}")
        gone = sorted(self.shown - set(keys))
        self.shown = set(keys)
        return list(markers), gone
