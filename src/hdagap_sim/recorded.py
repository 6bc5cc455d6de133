"""Recorded pedestrians replayed as agents (the ETH and Hotel sequences of EWAP).

The packaged copy (``data/ewap.npz``, see ``data/README.md``) has one row per pedestrian every
0.4 s. Replay is non-reactive: people do what they did, and never see the robot. Each person is
interpolated linearly between their rows onto the control grid ``t0 + k dt`` and exists only
between their first and last row (a gap in a person's rows is bridged by the same line).

Walking in (:class:`WalkIn`). Annotation begins where the annotators first marked a person,
which for most of them is not where they came from: in ETH 233 of 360 people, in Hotel 88 of
390, begin more than 2 m inside the area the sequence covers, some about 1 m from where the
robot is. Replayed as they are, they materialise there, which no sensor could have seen coming.
With a walk-in, a person who begins within ``clearance_m`` of the robot's crossing instead
walks in: back along the straight line of their first 0.4 s, at its speed, from where that line
is ``clearance_m`` from the crossing (at most ``max_s`` earlier). A person who begins farther
away, or whose first rows do not move, appears as recorded. The crowd is the same whatever the
robot does. The grid still starts at the recording's first row, so that an episode's start step
means the same time with and without a walk-in.

The whole sequence is resampled once per process onto a grid of step ``dt`` from its first row
(:func:`replay_grid`); an episode starts at a grid index, so every position it sees is an exact
interpolation and a step's motion is the straight segment between two grid samples.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np
import numpy.typing as npt

from hdagap_msgs_py.types import FloatArray

ROW_PERIOD_S = 0.4
"""Time between two annotation rows of a pedestrian (the dataset's 2.5 fps)."""

SEQUENCES = ("eth", "hotel")


@dataclass(frozen=True)
class Recording:
    """One sequence as rows: time (s), pedestrian id, position (m), sorted by id then time."""

    name: str
    time_s: FloatArray
    ped_id: npt.NDArray[np.int64]
    xy_m: FloatArray

    @property
    def n_pedestrians(self) -> int:
        return len(np.unique(self.ped_id))


@lru_cache(maxsize=len(SEQUENCES))
def load_recording(name: str) -> Recording:
    """The packaged sequence ``name`` (``eth`` or ``hotel``).

    Raises:
        ValueError: ``name`` is not a packaged sequence.
    """
    if name not in SEQUENCES:
        raise ValueError(f"unknown recorded crowd {name!r}; known: {', '.join(SEQUENCES)}")
    with resources.files("hdagap_sim").joinpath("data/ewap.npz").open("rb") as f, np.load(f) as z:
        frame = z[f"{name}_frame"].astype(np.int64)
        ped = z[f"{name}_ped_id"].astype(np.int64)
        xy = np.column_stack([z[f"{name}_x"], z[f"{name}_y"]]).astype(float)
        frames_per_row = int(z[f"{name}_frames_per_row"])
    time_s = frame * (ROW_PERIOD_S / frames_per_row)
    order = np.lexsort((time_s, ped))
    return Recording(name, time_s[order], ped[order], xy[order])


@dataclass(frozen=True)
class ReplayGrid:
    """A recording resampled on ``t_k = start_s + k dt``: who is where at each grid step.

    Attributes:
        dt_s: grid step.
        start_s: time of grid step 0 (the recording's first row).
        n_steps: grid steps covering the recording.
        offsets: (n_steps + 1,) rows of step ``k`` are ``offsets[k]:offsets[k + 1]``.
        ped_id: (rows,) pedestrian of each row.
        xy_m: (rows, 2) interpolated positions.
    """

    dt_s: float
    start_s: float
    n_steps: int
    offsets: npt.NDArray[np.int64]
    ped_id: npt.NDArray[np.int64]
    xy_m: FloatArray

    def first_rows(self) -> tuple[npt.NDArray[np.int64], FloatArray]:
        """Grid step and position at which each person's replay begins."""
        step = np.repeat(np.arange(self.n_steps), np.diff(self.offsets))
        _, first = np.unique(self.ped_id, return_index=True)
        return step[first], self.xy_m[first]

    def at(self, k: int) -> tuple[npt.NDArray[np.int64], FloatArray]:
        """Ids (sorted) and positions of the people present at grid step ``k``."""
        if not 0 <= k < self.n_steps:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 2))
        lo, hi = self.offsets[k], self.offsets[k + 1]
        return self.ped_id[lo:hi], self.xy_m[lo:hi]


@dataclass(frozen=True)
class WalkIn:
    """People walk in toward the segment ``a_xy_m``-``b_xy_m`` (the crossing) instead of
    appearing within ``clearance_m`` of it (see the module docstring).

    Attributes:
        a_xy_m, b_xy_m: the segment's ends, m.
        clearance_m: distance from the segment at which a person starts walking in, m.
        max_s: longest walk-in, s.
    """

    a_xy_m: tuple[float, float]
    b_xy_m: tuple[float, float]
    clearance_m: float
    max_s: float

    def __post_init__(self) -> None:
        if not (self.clearance_m >= 0 and self.max_s >= 0):
            raise ValueError(f"walk-in clearance_m and max_s must be >= 0, got {self}")

    def duration_s(self, first_xy_m: FloatArray, velocity_mps: FloatArray, dt_s: float) -> float:
        """How long before their first row a person at ``first_xy_m`` moving at
        ``velocity_mps`` walks in (0: they appear as recorded), a multiple of ``dt_s``."""
        if not np.any(velocity_mps):
            return 0.0
        back_s = dt_s * np.arange(int(np.floor(self.max_s / dt_s + 1e-9)) + 1)
        distance = segment_distance(
            first_xy_m - back_s[:, None] * velocity_mps, self.a_xy_m, self.b_xy_m
        )
        # The first time back at which the person is far enough (0: they already are).
        far = np.flatnonzero(distance >= self.clearance_m)
        return float(back_s[far[0]] if len(far) else back_s[-1])


def segment_distance(
    xy_m: FloatArray, a_xy_m: tuple[float, float], b_xy_m: tuple[float, float]
) -> FloatArray:
    """Distance of each point of ``xy_m`` (n, 2) from the segment ``a``-``b``, m."""
    a, b = np.asarray(a_xy_m, float), np.asarray(b_xy_m, float)
    length = float(np.hypot(*(b - a)))
    along = (b - a) / length if length > 0 else np.zeros(2)
    s = np.clip((xy_m - a) @ along, 0.0, length)
    return np.hypot(*(xy_m - (a + s[:, None] * along)).T)


@lru_cache(maxsize=8)
def replay_grid(name: str, dt_s: float, walk_in: WalkIn | None = None) -> ReplayGrid:
    """The recording ``name`` resampled every ``dt_s`` (cached per process), people walking in
    as ``walk_in`` says (see the module docstring)."""
    rec = load_recording(name)
    start_s = float(rec.time_s.min())
    n_steps = int(np.floor((rec.time_s.max() - start_s) / dt_s + 1e-9)) + 1
    steps, ids, xys = [], [], []
    bounds = np.flatnonzero(np.diff(rec.ped_id)) + 1
    for rows in np.split(np.arange(len(rec.ped_id)), bounds):
        t, xy = rec.time_s[rows], rec.xy_m[rows]
        if walk_in is not None and len(t) > 1:
            velocity = (xy[1] - xy[0]) / (t[1] - t[0])
            lead_s = walk_in.duration_s(xy[0], velocity, dt_s)
            if lead_s > 0:
                t = np.concatenate([[t[0] - lead_s], t])
                xy = np.vstack([xy[0] - lead_s * velocity, xy])
        # Grid steps within [first row, last row]; the tolerance keeps an endpoint that is a
        # grid time up to rounding.
        k_lo = max(0, int(np.ceil((t[0] - start_s) / dt_s - 1e-9)))
        k_hi = int(np.floor((t[-1] - start_s) / dt_s + 1e-9))
        k = np.arange(k_lo, k_hi + 1)
        if len(k) == 0:
            continue
        tk = start_s + k * dt_s
        steps.append(k)
        ids.append(np.full(len(k), rec.ped_id[rows[0]]))
        xys.append(np.column_stack([np.interp(tk, t, xy[:, 0]), np.interp(tk, t, xy[:, 1])]))
    step = np.concatenate(steps)
    ped = np.concatenate(ids)
    xy = np.concatenate(xys)
    # Sorted by grid step, then id: the people of a step are a contiguous run, ids ascending.
    order = np.lexsort((ped, step))
    offsets = np.searchsorted(step[order], np.arange(n_steps + 1))
    return ReplayGrid(dt_s, start_s, n_steps, offsets.astype(np.int64), ped[order], xy[order])
