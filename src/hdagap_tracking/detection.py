"""Agent detection in a laser scan: segmentation and known-radius circle fits.

The scan carries no identities, so agents are found geometrically:

1. **Segmentation.** Valid beams (finite, ``range_min <= rho <= range_max``, ``rho > 0``) are
   chained while consecutive hit points are closer than ``jump_threshold_m`` and few beams
   without a return lie between them. A 360 degree scan is circular, so the last beam chains to
   the first and an agent straddling +-pi stays one segment.
2. **Known-radius fit.** With range noise sigma = 0.01 m on agents of radius r = 0.05 m a free
   radius is barely observable on the short arcs a lidar sees, so each segment's centre ``c``
   solves ``min_c sum_i e_i^2`` with ``e_i = |p_i - c| - r`` over its hit points ``p_i``, for
   all segments at once (sums per segment by ``np.add.reduceat``). The start is the arc centroid
   pushed away from the sensor by the distance an arc's centroid lies from its circle's centre,
   so the iteration starts on the far side even for the flat caps of agents at the range limit.
3. **Splitting.** Agents pass through each other and line up behind one another, so a segment
   may hold several agents. It is examined when one circle does not explain it: its beams span
   a wider angle than one circle at the fitted distance subtends, or its residual fails a
   chi-square goodness-of-fit test. Its best split into two runs of beams (least total squared
   residual, every split point scored at once by prefix sums of the linearised fits) is
   accepted when it lowers the cost by more than ``split_cost_drop`` noise variances (a
   likelihood-ratio test) and the two centres differ. Halves are examined again, up to
   ``max_split_rounds`` times.

Each detection gets a covariance from the fit's linearisation. The geometric residual of a hit
is its range error times ``cos(beta)`` (``beta`` the angle between beam and circle normal), so
for the unweighted fit ``Cov(c) = sigma^2 A^-1 B A^-1`` with ``A = sum n_i n_i^T`` and
``B = sum cos^2(beta_i) n_i n_i^T`` (``n_i`` the unit normals). Detections whose covariance is
too wide are dropped: they are caps at the range limit, where most returns are censored (a
noisy range beyond ``range_max`` reads ``inf``), the survivors read short, and the linearisation
no longer describes the error (measured: beyond a centre distance of ~0.235 m in the paper's
scenario, errors of 1-3 cm against a claimed 5 mm). A floor ``covariance_floor_m`` covers the
rest of what the linearisation misses (a remaining bias of ~0.5 mm towards the sensor, lateral
errors ~30 % above the claim).

Points are complex numbers ``x + iy`` internally: a unit normal ``n`` then gives
``n n^T = (I + [[Re n^2, Im n^2], [Im n^2, -Re n^2]]) / 2``, so the 2x2 normal equations of a
fit need only the sums of ``n^2`` and ``n e``, and fewer numpy calls (which dominate the cost of
fits on a few hundred points).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt
from scipy.stats import chi2

from hdagap_msgs_py.scan_check import covers_full_circle
from hdagap_msgs_py.types import FloatArray, LaserScanData, RobotState
from hdagap_msgs_py.validation import NON_NEGATIVE, OPEN_UNIT_INTERVAL, POSITIVE, at_least, require
from hdagap_tracking.kalman import eigenvalues_2x2

IntArray = npt.NDArray[np.intp]
ComplexArray = npt.NDArray[np.complex128]

_GAUSS_NEWTON_STEPS = 2
"""Fits take Gauss-Newton steps first (robust from a rough start), then Newton steps."""

_SPLIT_PASSES = 2
"""Rounds of scoring every split point and refitting the best split's halves."""


@dataclass(frozen=True)
class DetectorParams:
    """Parameters of :func:`detect_agents`.

    Attributes:
        agent_radius_m: known radius of every agent (the paper's 0.05 m).
        range_noise_sigma_m: standard deviation of the range noise (the paper's 0.01 m); scales
            the residual tests and the detection covariance.
        jump_threshold_m: consecutive hit points further apart than this start a new segment
            (a lone point this far from both neighbours is dropped as an outlier). Points on
            one circle are a few mm apart, the difference of two noisy ranges has a standard
            deviation of 0.014 m, so
            0.06 m (4.2 sigma) rarely cuts an agent in two; an agent behind a smaller jump is
            separated by the split test.
        max_gap_beams: beams without a return bridged inside a segment (invalid readings,
            NaN or below ``range_min``, are bridged whatever their number). One keeps an agent
            whole when a single noisy return overshoots ``range_max``.
        max_censored_gap_beams: the same between two returns within ``censoring_band_sigmas``
            noise deviations of ``range_max``: there about every other return of a cap is
            censored, and missing beams are no evidence of free space.
        censoring_band_sigmas: width of that band, in noise deviations.
        min_beams: segments (and split halves) with fewer beams are not fitted; three is the
            fewest that fix a centre and leave a residual to test.
        fit_iterations: steps per circle fit (two Gauss-Newton, then Newton); four converge to
            a few micrometres.
        goodness_of_fit_p: a segment whose squared residual sum exceeds the ``1 - p`` quantile
            of chi-square(m - 2) in noise variances is examined for a split.
        extent_tolerance_rad: a segment whose beams span more than the ``2 asin(r / D)`` that
            one circle at the fitted distance ``D`` subtends, plus this, is examined for a split.
            A beam returns exactly when it meets the circle, so the span is known to a beam at
            each end; 4 degrees also cover the fitted distance's error at close range.
        split_cost_drop: a split is accepted when it lowers the squared residual sum by more
            than this many noise variances. For one circle the drop is roughly chi-square with
            three degrees of freedom (two centre coordinates and the split point), whose 1e-6
            tail starts at 30.
        min_split_separation_m: a split whose two centres are closer than this is rejected: the
            halves then describe one agent (or two that no scan resolves).
        max_split_rounds: how often halves are examined again (up to 2^rounds agents a segment).
        max_detection_sigma_m: detections whose covariance has a larger standard deviation
            along some axis are dropped (see the module notes); 6 mm keeps agents whose nearest
            point is about 2 sigma inside ``range_max``.
        covariance_floor_m: standard deviation added on both axes of every detection
            covariance.
        split_covariance_floor_m: the same, instead, for detections from a split segment: a
            beam or two given to the wrong agent near the junction moves both centres, which
            no residual shows. Measured on overlapping or touching pairs at 0.1-0.2 m: errors
            of 6-13 mm RMS.
    """

    agent_radius_m: float = 0.05
    range_noise_sigma_m: float = 0.01
    jump_threshold_m: float = 0.06
    max_gap_beams: int = 1
    max_censored_gap_beams: int = 3
    censoring_band_sigmas: float = 3.0
    min_beams: int = 3
    fit_iterations: int = 4
    goodness_of_fit_p: float = 0.01
    extent_tolerance_rad: float = math.radians(4.0)
    split_cost_drop: float = 30.0
    min_split_separation_m: float = 0.015
    max_split_rounds: int = 3
    max_detection_sigma_m: float = 0.006
    covariance_floor_m: float = 0.0015
    split_covariance_floor_m: float = 0.008

    def __post_init__(self) -> None:
        require(
            self,
            "detector",
            agent_radius_m=POSITIVE,
            range_noise_sigma_m=POSITIVE,
            jump_threshold_m=POSITIVE,
            max_gap_beams=NON_NEGATIVE,
            max_censored_gap_beams=NON_NEGATIVE,
            censoring_band_sigmas=NON_NEGATIVE,
            min_beams=at_least(3),
            fit_iterations=at_least(1),
            goodness_of_fit_p=OPEN_UNIT_INTERVAL,
            extent_tolerance_rad=NON_NEGATIVE,
            split_cost_drop=POSITIVE,
            min_split_separation_m=NON_NEGATIVE,
            max_split_rounds=NON_NEGATIVE,
            max_detection_sigma_m=POSITIVE,
            covariance_floor_m=NON_NEGATIVE,
            split_covariance_floor_m=NON_NEGATIVE,
        )


@dataclass(frozen=True)
class _Fits:
    """Known-radius fits of a batch of runs of points, one row per run, in ``base_scan``."""

    centres: ComplexArray
    """(s,) centres ``x + iy`` (m)."""
    cost_m2: FloatArray
    """(s,) sums of squared residuals."""
    cov_m2: FloatArray
    """(s, 2, 2) linearised covariances (without the floor)."""
    faces_sensor: npt.NDArray[np.bool_]
    """(s,) whether the points lie on the side of the circle facing the sensor, as they must."""
    split: npt.NDArray[np.bool_]
    """(s,) whether the run is part of a split segment."""

    def rows(self, index: IntArray) -> _Fits:
        return _Fits(
            self.centres[index],
            self.cost_m2[index],
            self.cov_m2[index],
            self.faces_sensor[index],
            self.split[index],
        )


def detect_agents(scan: LaserScanData, pose: RobotState, params: DetectorParams) -> FloatArray:
    """Centres of the agents seen in a scan.

    Args:
        scan: the scan, in ``base_scan`` (which coincides with ``base_link``).
        pose: the robot pose in ``odom`` at the scan's time.
        params: detector parameters.

    Returns:
        (k, 2) agent centres in ``odom``.
    """
    return detect_agents_with_covariance(scan, pose, params)[0]


def detect_agents_with_covariance(
    scan: LaserScanData, pose: RobotState, params: DetectorParams
) -> tuple[FloatArray, FloatArray]:
    """Centres of the agents seen in a scan, with the covariance of each centre.

    Args:
        scan: the scan, in ``base_scan`` (which coincides with ``base_link``).
        pose: the robot pose in ``odom`` at the scan's time.
        params: detector parameters.

    Returns:
        ``(centres, covariances)``: (k, 2) centres and (k, 2, 2) covariances in ``odom``.
    """
    points, angles, starts = _segment(scan, params)
    if len(starts) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2, 2))
    fits, extent_rad = _split_segments(points, angles, starts, params)
    sharp = eigenvalues_2x2(fits.cov_m2)[:, 0] <= params.max_detection_sigma_m**2
    keep = np.flatnonzero(sharp & fits.faces_sensor)
    fits, extent_rad = fits.rows(keep), extent_rad[keep]

    floor = np.where(fits.split, params.split_covariance_floor_m, params.covariance_floor_m)
    cov = fits.cov_m2 + (floor**2)[:, None, None] * np.eye(2)
    # A run wider than one circle (beyond a beam at each end) that was not split is a cluster
    # the scan cannot resolve: its centre may lie anywhere across half the excess width.
    distance = np.abs(fits.centres)
    excess_m = distance * np.maximum(
        extent_rad - _subtended_rad(distance, params) - 2 * abs(scan.angle_increment_rad), 0.0
    )
    across = 1j * fits.centres / distance
    across_xy = np.column_stack([across.real, across.imag])
    cov += (0.5 * excess_m)[:, None, None] ** 2 * across_xy[:, :, None] * across_xy[:, None, :]

    heading = complex(math.cos(pose.yaw_rad), math.sin(pose.yaw_rad))
    centres = fits.centres * heading + complex(pose.x_m, pose.y_m)
    rot = np.array([[heading.real, -heading.imag], [heading.imag, heading.real]])
    return np.column_stack([centres.real, centres.imag]), rot @ cov @ rot.T


def valid_returns(scan: LaserScanData) -> npt.NDArray[np.bool_]:
    """Which beams returned a hit: finite, positive, within ``[range_min, range_max]``."""
    ranges = np.asarray(scan.ranges_m, dtype=float)
    with np.errstate(invalid="ignore"):
        return (
            np.isfinite(ranges)
            & (ranges >= scan.range_min_m)
            & (ranges <= scan.range_max_m)
            & (ranges > 0.0)
        )


def _segment(
    scan: LaserScanData, params: DetectorParams
) -> tuple[ComplexArray, FloatArray, IntArray]:
    """Hit points of the valid beams, grouped into runs of at least ``min_beams``.

    Returns:
        ``(points, angles, starts)``: (m,) hit points ``x + iy`` in ``base_scan``, ordered so
        that each segment is a contiguous run; their (m,) beam angles, increasing along each run
        (also through +-pi); and the (s,) index of each run's first point.
    """
    ranges = np.asarray(scan.ranges_m, dtype=float)
    n_beams = len(ranges)
    valid = valid_returns(scan)
    with np.errstate(invalid="ignore"):
        # A beam without a return (inf, beyond range_max) is evidence of free space and may
        # separate two agents; an invalid reading (NaN, below range_min, zero) is not.
        free = ranges > scan.range_max_m
    beam = np.flatnonzero(valid)
    if len(beam) < params.min_beams:
        return np.zeros(0, dtype=complex), np.zeros(0), np.zeros(0, dtype=np.intp)
    angles = scan.angles_rad[beam]
    points = ranges[beam] * np.exp(1j * angles)
    # A lone return far from both neighbours, which are close to each other, is an outlier
    # (3 sigma: one beam in 370); left in, it would cut its agent in two. A partial scan's end
    # points have a neighbour on one side only (none across the uncovered sector).
    circular = covers_full_circle(n_beams, scan.angle_increment_rad)
    index = np.arange(len(beam))
    prv, nxt = (index - 1) % len(beam), (index + 1) % len(beam)
    threshold = params.jump_threshold_m
    outlier = (
        (np.abs(points - points[prv]) > threshold)
        & (np.abs(points - points[nxt]) > threshold)
        & (np.abs(points[nxt] - points[prv]) <= threshold)
    )
    if not circular:
        outlier[[0, -1]] = False
    beam, angles, points = beam[~outlier], angles[~outlier], points[~outlier]
    if len(beam) < params.min_beams:
        return np.zeros(0, dtype=complex), np.zeros(0), np.zeros(0, dtype=np.intp)
    rho = ranges[beam]

    # link[k]: point k chains to point k + 1 (the last to the first in a circular scan).
    nxt = (np.arange(len(beam)) + 1) % len(beam)
    free_so_far = np.cumsum(free)[beam]
    free_between = free_so_far[nxt] - free_so_far
    free_between[-1] += np.count_nonzero(free)
    near_limit = rho >= scan.range_max_m - params.censoring_band_sigmas * params.range_noise_sigma_m
    max_free = np.where(
        near_limit & near_limit[nxt], params.max_censored_gap_beams, params.max_gap_beams
    )
    link = (free_between <= max_free) & (np.abs(points[nxt] - points) <= threshold)
    breaks = np.flatnonzero(~link)
    if not circular:
        link[-1] = False
    elif len(breaks) > 0:
        # Start the sequence right after a break: every run is then contiguous, including one
        # that wraps through +-pi (its angles continue past the wrap).
        first = breaks[0] + 1
        points = np.concatenate([points[first:], points[:first]])
        angles = np.concatenate(
            [angles[first:], angles[:first] + math.copysign(2 * math.pi, scan.angle_increment_rad)]
        )
        link = np.concatenate([link[first:], link[:first]])
    run_starts = np.concatenate([[0], np.flatnonzero(~link[:-1]) + 1])
    lengths = np.diff(np.append(run_starts, len(points)))
    keep = lengths >= params.min_beams
    kept_lengths = lengths[keep]
    kept = np.repeat(keep, lengths)
    return points[kept], angles[kept], np.cumsum(kept_lengths) - kept_lengths


def _split_segments(
    points: ComplexArray, angles: FloatArray, starts: IntArray, params: DetectorParams
) -> tuple[_Fits, FloatArray]:
    """Fit every segment and split those that hold more than one agent.

    Returns:
        The fits of the final runs, in scan order, and the angles (rad) their beams span.
    """
    lengths = np.diff(np.append(starts, len(points)))
    fits = _fit_known_radius(points, starts, lengths, params)
    # Two noisy returns of one agent can lie further apart than the jump threshold (4 sigma,
    # a few times in a thousand scans of a close agent); its two runs then fit nearly the same
    # centre. Neighbouring runs whose centres are within one radius are rejoined; if they are
    # two agents after all, one circle does not explain the union and the split test below
    # separates them again.
    rejoin = _same_agent_neighbours(angles, starts, fits, params)
    if np.any(rejoin):
        if rejoin[-1]:
            # The last run continues into the first through the scan's wrap: move it to the
            # front so that the two are contiguous, its angles one turn lower.
            turn = math.copysign(2 * math.pi, angles[1] - angles[0])
            cut = starts[-1]
            points = np.concatenate([points[cut:], points[:cut]])
            angles = np.concatenate([angles[cut:] - turn, angles[:cut]])
            starts = np.concatenate([[0], starts[:-1] + len(points) - cut])
            rejoin = np.concatenate([[True], rejoin[:-1]])
        starts = np.delete(starts, np.flatnonzero(rejoin[:-1]) + 1)
        lengths = np.diff(np.append(starts, len(points)))
        fits = _fit_known_radius(points, starts, lengths, params)
    for _ in range(params.max_split_rounds):
        suspect = np.flatnonzero(_needs_split_search(angles, starts, lengths, fits, params))
        if len(suspect) == 0:
            break
        split_at, left, right = _best_splits(points, starts[suspect], lengths[suspect], params)
        cost_drop = fits.cost_m2[suspect] - left.cost_m2 - right.cost_m2
        accept = np.flatnonzero(
            (cost_drop > params.split_cost_drop * params.range_noise_sigma_m**2)
            & (np.abs(left.centres - right.centres) >= params.min_split_separation_m)
        )
        if len(accept) == 0:
            break
        # Rows of the pool: the current fits, then the left and the right halves. A split run
        # takes its left half's row; its right half joins with its own start, and sorting by
        # start restores scan order.
        pool = _concatenate(fits, left, right)
        pool.split[len(starts) :] = True
        row = np.arange(len(starts))
        row[suspect[accept]] = len(starts) + accept
        row = np.concatenate([row, len(starts) + len(suspect) + accept])
        starts = np.concatenate([starts, starts[suspect[accept]] + split_at[accept]])
        order = np.argsort(starts, kind="stable")
        starts = starts[order]
        lengths = np.diff(np.append(starts, len(points)))
        fits = pool.rows(row[order])
    return fits, np.abs(angles[starts + lengths - 1] - angles[starts])


def _same_agent_neighbours(
    angles: FloatArray, starts: IntArray, fits: _Fits, params: DetectorParams
) -> npt.NDArray[np.bool_]:
    """(s,) whether run ``i`` and the next run (the last: the first, through the wrap of a
    circular scan) may be pieces of one agent.

    Adjacent: at most ``max_censored_gap_beams`` beams lie between them. One agent, possibly:
    their fitted centres are within ``agent_radius_m``.
    """
    if len(starts) < 2:
        return np.zeros(len(starts), dtype=bool)
    step = np.min(np.abs(np.diff(angles)))
    turn = math.copysign(2 * math.pi, angles[starts[0] + 1] - angles[starts[0]])
    first = angles[starts]
    last = angles[np.append(starts[1:], len(angles)) - 1]
    gap_rad = np.abs(np.append(first[1:], first[0] + turn) - last)
    adjacent = gap_rad <= (params.max_censored_gap_beams + 1.5) * abs(step)
    close = np.abs(np.roll(fits.centres, -1) - fits.centres) < params.agent_radius_m
    return adjacent & close


def _needs_split_search(
    angles: FloatArray,
    starts: IntArray,
    lengths: IntArray,
    fits: _Fits,
    params: DetectorParams,
) -> npt.NDArray[np.bool_]:
    """Which runs one circle does not explain (among those long enough to split)."""
    extent = np.abs(angles[starts + lengths - 1] - angles[starts])
    too_wide = extent > _subtended_rad(np.abs(fits.centres), params) + params.extent_tolerance_rad
    # Table sizes are powers of two so that the cache sees few distinct keys.
    quantile = _chi2_quantiles(params.goodness_of_fit_p, 1 << int(lengths.max()).bit_length())
    misfit = fits.cost_m2 / params.range_noise_sigma_m**2 > quantile[lengths]
    return (too_wide | misfit) & (lengths >= 2 * params.min_beams)


def _subtended_rad(distance_m: FloatArray, params: DetectorParams) -> FloatArray:
    """Angle one agent at a centre distance subtends, ``2 asin(r / D)``."""
    return 2 * np.arcsin(np.minimum(params.agent_radius_m / distance_m, 1.0))


@lru_cache(maxsize=8)
def _chi2_quantiles(p: float, n: int) -> FloatArray:
    """``q[m]``: the ``1 - p`` quantile of chi-square(max(m - 2, 1)), for ``m = 0..n``.

    Cached: ``scipy.stats`` takes ~0.5 ms a call, longer than the fits of a whole scan.
    """
    return np.asarray(chi2.ppf(1 - p, np.maximum(np.arange(n + 1) - 2, 1)), dtype=float)


def _best_splits(
    points: ComplexArray, starts: IntArray, lengths: IntArray, params: DetectorParams
) -> tuple[IntArray, _Fits, _Fits]:
    """Best split of each run into two, by least total squared residual.

    Every split point is scored at once with the fits linearised about guesses of the two
    centres (:func:`_best_linearised_split`), which also moves the guesses one Gauss-Newton
    step for the best split. The first guesses are arc centres of the first and the last third
    of the run; after :data:`_SPLIT_PASSES` passes the best split's halves are fitted fully.

    Returns:
        ``(split_at, left, right)``: (s,) offsets of the first point of each right half and the
        fits of the left and right halves.
    """
    n = len(starts)
    third = np.maximum(lengths // 3, params.min_beams)
    guess = _arc_centres(
        points,
        np.concatenate([starts, starts + lengths - third]),
        np.concatenate([third, third]),
        params,
    )
    for _ in range(_SPLIT_PASSES):
        best, guess = _best_linearised_split(points, starts, lengths, guess, params)
    halves = _fit_known_radius(
        points,
        np.concatenate([starts, starts + best]),
        np.concatenate([best, lengths - best]),
        params,
        guess,
    )
    return best, halves.rows(np.arange(n)), halves.rows(np.arange(n, 2 * n))


def _best_linearised_split(
    points: ComplexArray,
    starts: IntArray,
    lengths: IntArray,
    guess: ComplexArray,
    params: DetectorParams,
) -> tuple[IntArray, ComplexArray]:
    """Split offsets minimising the linearised cost of the two halves.

    With residuals linearised about a centre ``c0``, ``e_i(c) ~ e_i - n_i . (c - c0)``, the
    least cost of a run is ``sum e^2 - b^T A^-1 b``, reached at ``c0 + A^-1 b``, with
    ``A = sum n n^T``, ``b = sum n e``: sums that prefix sums give for every split point at once
    (left halves about the left guesses, right halves about the right ones).

    Args:
        points: hit points; with ``starts`` and ``lengths`` the runs, as for
            :func:`_fit_known_radius`.
        starts: (s,) first point of each run.
        lengths: (s,) number of points of each run.
        guess: (2 s,) centre guesses, for the left halves then for the right halves.
        params: detector parameters.

    Returns:
        ``(split_at, centres)``: (s,) offsets of the first point of the right halves, each
        leaving ``min_beams`` a side, and the (2 s,) centres of the linearised fits of the
        halves, ordered as ``guess``.
    """
    n = len(starts)
    pts = points[_concatenated_ranges(starts, lengths)]
    label = np.repeat(np.arange(n), lengths)
    # All points about their left guess, then all about their right guess, in one batch.
    both = np.concatenate([pts, pts])
    normal, e, _, _ = _residuals(
        both, both / np.abs(both), np.concatenate([guess[:n][label], guess[n:][label]]), params
    )
    cumulative = np.vstack(
        [np.zeros((1, 3)), np.cumsum(np.column_stack([normal * normal, normal * e, e * e]), axis=0)]
    )

    n_cand = lengths - 2 * params.min_beams + 1
    run = np.repeat(np.arange(n), n_cand)
    first = np.cumsum(n_cand) - n_cand
    k = params.min_beams + np.arange(len(run)) - first[run]
    begin = (np.cumsum(lengths) - lengths)[run]
    # Right halves index the second copy, len(pts) further on.
    left = cumulative[begin + k] - cumulative[begin]
    right = cumulative[len(pts) + begin + lengths[run]] - cumulative[len(pts) + begin + k]
    count = np.concatenate([k, lengths[run] - k])
    step, cost = _linearised_solution(np.concatenate([left, right]), count)
    best = np.lexsort((cost[: len(k)] + cost[len(k) :], run))[first]
    return k[best], guess + step[np.concatenate([best, len(k) + best])]


def _linearised_solution(moments: ComplexArray, count: IntArray) -> tuple[ComplexArray, FloatArray]:
    """Step ``A^-1 b`` and least cost ``sum e^2 - b^T A^-1 b`` of linearised fits.

    Args:
        moments: rows ``[sum n^2, sum n e, sum e^2]`` of each fit.
        count: number of points of each fit.

    ``A = (m I + [[Re S, Im S], [Im S, -Re S]]) / 2`` with ``S = sum n^2``, so
    ``A^-1 b = 2 (m b - S conj(b)) / (m^2 - |S|^2)`` and ``b^T A^-1 b = Re(conj(b) A^-1 b)``.
    """
    s, b, ee = moments[:, 0], moments[:, 1], moments[:, 2].real
    step = 2 * (count * b - s * b.conjugate()) / (count * count - (s * s.conjugate()).real)
    return step, ee - (b.conjugate() * step).real


def _fit_known_radius(
    points: ComplexArray,
    starts: IntArray,
    lengths: IntArray,
    params: DetectorParams,
    start: ComplexArray | None = None,
) -> _Fits:
    """Known-radius least-squares circle fits of runs of points, all at once.

    Minimises ``f(c) = sum_i e_i^2 / 2`` with ``de_i/dc = -n_i`` and
    ``d2e_i/dc2 = (I - n_i n_i^T) / |p_i - c|``. Residuals are not small (sigma / r = 0.2), so
    Gauss-Newton (``H ~ sum n n^T``) converges only linearly, at times by a factor 2 a step;
    after two such steps from the start, Newton steps use the full Hessian
    ``H = sum n n^T + (e / |p - c|) (I - n n^T)``, falling back to Gauss-Newton where it is not
    positive definite. In complex form ``H = ((m + W) I + [[Re Q, Im Q], [Im Q, -Re Q]]) / 2``
    with ``W = sum e / |p - c|``, ``Q = sum (1 - e / |p - c|) n^2``, and the step solving
    ``H dc = b = sum n e`` is ``dc = 2 (M b - Q conj(b)) / (M^2 - |Q|^2)`` with ``M = m + W``.

    Args:
        points: (m,) hit points in ``base_scan``; run ``j`` is
            ``points[starts[j] : starts[j] + lengths[j]]``. Runs may overlap.
        starts: (s,) first point of each run.
        lengths: (s,) number of points of each run (each >= 2).
        params: detector parameters (radius, noise, iterations).
        start: (s,) centres to start from; by default each run's arc centroid, pushed away
            from the sensor.

    Returns:
        The fits.
    """
    pts = points[_concatenated_ranges(starts, lengths)]
    packed = np.cumsum(lengths) - lengths
    label = np.repeat(np.arange(len(starts)), lengths)
    beam = pts / np.abs(pts)
    centre = _arc_centres(points, starts, lengths, params) if start is None else start

    moments = np.empty((len(pts), 4), dtype=complex)
    for step in range(params.fit_iterations):
        normal, e, _, dist = _residuals(pts, beam, centre[label], params)
        moments[:, 0] = normal * normal
        moments[:, 1] = normal * e
        if step < _GAUSS_NEWTON_STEPS:
            s = np.add.reduceat(moments[:, :2], packed, axis=0)
            m, q = lengths, s[:, 0]
        else:
            moments[:, 2] = e / dist
            moments[:, 3] = moments[:, 2] * moments[:, 0]
            s = np.add.reduceat(moments, packed, axis=0)
            m, q = lengths + s[:, 2].real, s[:, 0] - s[:, 3]
            indefinite = m <= np.abs(q)
            m = np.where(indefinite, lengths, m)
            q = np.where(indefinite, s[:, 0], q)
        b = s[:, 1]
        centre = centre + 2 * (m * b - q * b.conjugate()) / (m * m - (q * q.conjugate()).real)

    normal, e, cos_beta, _ = _residuals(pts, beam, centre[label], params)
    cos2 = cos_beta * cos_beta
    n2 = normal * normal
    s = np.add.reduceat(np.column_stack([n2, cos2 * n2, cos2, e * e, cos_beta]), packed, axis=0)
    a = _normal_matrix(lengths, s[:, 0])
    a_inv = np.linalg.inv(a)
    cov = params.range_noise_sigma_m**2 * a_inv @ _normal_matrix(s[:, 2].real, s[:, 1]) @ a_inv
    return _Fits(centre, s[:, 3].real, cov, s[:, 4].real < 0.0, np.zeros(len(starts), bool))


def _arc_centres(
    points: ComplexArray, starts: IntArray, lengths: IntArray, params: DetectorParams
) -> ComplexArray:
    """Start centres for fits: each run's centroid, pushed away from the sensor.

    An arc of half-angle alpha (about its centre) has its centroid ``r sin(alpha) / alpha``
    from the centre, on the side of the sensor, and the chord between its ends is
    ``2 r sin(alpha)``.
    """
    r = params.agent_radius_m
    end = starts + lengths - 1
    cumulative = np.cumsum(points)
    centroid = (cumulative[end] - cumulative[starts] + points[starts]) / lengths
    alpha = np.arcsin(np.minimum(np.abs(points[end] - points[starts]) / (2 * r), 1.0))
    return centroid + r * np.sinc(alpha / np.pi) * centroid / np.abs(centroid)


def _normal_matrix(weight: FloatArray | IntArray, n2: ComplexArray) -> FloatArray:
    """``sum w n n^T`` as (s, 2, 2) from ``sum w`` and ``sum w n^2``."""
    out = np.empty((len(n2), 2, 2))
    out[:, 0, 0] = 0.5 * (weight + n2.real)
    out[:, 1, 1] = 0.5 * (weight - n2.real)
    out[:, 0, 1] = out[:, 1, 0] = 0.5 * n2.imag
    return out


def _residuals(
    points: ComplexArray, beam: ComplexArray, centre: ComplexArray, params: DetectorParams
) -> tuple[ComplexArray, FloatArray, FloatArray, FloatArray]:
    """Geometric residuals of hit points against circles, corrected for their curvature bias.

    A range error ``n`` moves a point along its beam, not along the circle normal, so
    ``|p - c| = r + n cos(beta) + n^2 sin^2(beta) / (2 r) + O(n^3)``: noisy points lie outside
    the circle on average, which pulls fitted centres towards the sensor (by ~0.5 mm here).
    The expected excess ``sigma^2 sin^2(beta) / (2 r)`` is subtracted.

    Args:
        points: (m,) hit points.
        beam: (m,) unit beam directions.
        centre: (m,) circle centre for each point.
        params: detector parameters (radius, noise).

    Returns:
        ``(normal, residual, cos_beta, distance)``: (m,) unit normals from the centre to the
        points, (m,) residuals, (m,) ``beam . normal``, which is ``-cos(beta)`` on the side of a
        circle facing the sensor, and (m,) distances from the centre.
    """
    r = params.agent_radius_m
    d = points - centre
    dist = np.abs(d)
    normal = d / dist
    cos_beta = (normal * beam.conjugate()).real
    excess = params.range_noise_sigma_m**2 / (2 * r) * (1.0 - cos_beta * cos_beta)
    return normal, dist - r - excess, cos_beta, dist


def _concatenate(*parts: _Fits) -> _Fits:
    return _Fits(
        np.concatenate([p.centres for p in parts]),
        np.concatenate([p.cost_m2 for p in parts]),
        np.concatenate([p.cov_m2 for p in parts]),
        np.concatenate([p.faces_sensor for p in parts]),
        np.concatenate([p.split for p in parts]),
    )


def _concatenated_ranges(starts: IntArray, lengths: IntArray) -> IntArray:
    """``concatenate([arange(s, s + n) for s, n in zip(starts, lengths)])`` without a loop."""
    offsets = np.cumsum(lengths) - lengths
    return np.repeat(starts - offsets, lengths) + np.arange(int(lengths.sum()))
