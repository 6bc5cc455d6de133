"""Robust safe distances from track uncertainty (paper section V, algorithm 2).

For track ``j`` with state covariance ``Sigma_0`` the constant-velocity model predicts, ``i``
steps of ``dt`` ahead,

    Sigma_i = F^i Sigma_0 (F^i)^T + sum_{k<i} F^k Q (F^k)^T,

and because the process noise is continuous white acceleration both terms are closed forms
of ``t = i dt``: ``F^i = F(t)`` and the accumulated noise is ``Q(t)`` (see
:mod:`hdagap_tracking.kalman`). With ``lambda_1, lambda_2`` the eigenvalues of the position
block ``Sigma_{i,o}`` and ``k_eps`` the ``1 - eps`` quantile of chi-square with 2 degrees of
freedom, the error of the predicted centre satisfies (theorem 1)

    P(|Delta o_i| <= sum_n sqrt(k_eps lambda_n)) >= 1 - eps,

since ``Delta o_i^T Sigma_{i,o}^-1 Delta o_i <= k_eps`` (probability ``1 - eps``) is an ellipse with
semi-axes ``sqrt(k_eps lambda_n)``, inside the disc of radius ``sqrt(k_eps lambda_1)`` and so inside
the one of the sum. The robust safe distance is

    d_safe[j, i] = min(r_ins + sum_n sqrt(k_eps lambda_n), d_safe_max),

used by the planner in place of ``r_ins``. The cap may grow with the number of tracks the
robot holds, which its sensor range makes a measure of how crowded its surroundings are
(:func:`safe_distance_cap`). The covariance of a track in contact with another (their discs
touch, so the scan may show the two as one blob) can be widened before the prediction
(:func:`contact_tracks`, ``contact_inflation``): such tracks are off by about twice what their
covariance says. The first step at which some track's uncapped value reaches the
cap is where the prediction stops being useful: the planner replans after that many steps. A
value of 0 (a track already too uncertain now) asks for a replan at once; the planner decides
how to honour it.

``scripts/bound_coverage.py`` measures how often the agents really end up beyond the bound. On
the recorded crowds 1.4-4.4 % of the people do, from 0.5 to 3 s ahead (the white-noise
acceleration grows the bound faster than the people's errors grow); on paper-100 about 2-4 %,
but 4-8 % of the tracks that touch another (docs/experiments.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt
from scipy.stats import chi2

from hdagap_msgs_py.types import SafeDistances
from hdagap_msgs_py.validation import NON_NEGATIVE, OPEN_UNIT_INTERVAL, POSITIVE, at_least, require
from hdagap_tracking import kalman


@dataclass(frozen=True)
class UncertaintyParams:
    """Parameters of :func:`robust_safe_distances`.

    Attributes:
        horizon_steps: ``N``, the planning horizon in steps (the paper's 30).
        dt_s: step of the horizon (the paper's 0.1 s).
        epsilon: allowed probability that an agent lies beyond its bound (the paper's 0.05,
            ``k_eps = 5.99``).
        r_ins_m: inflated radius without uncertainty: the collision distance 0.05 m plus a
            0.01 m margin.
        d_safe_max_m: upper bound on the safe distance. 0.12 m lets a well-tracked agent (a few
            mm/s of velocity uncertainty) stay below it over the 3 s horizon while a freshly
            confirmed track reaches it after about a second.
        process_noise_q_m2ps3: process noise of the prediction; it must match the tracker's.
        crowd_free_tracks: number of tracks the robot can hold before the cap grows. With the
            paper's 0.2 m sensor the robot holds at most 2 tracks on nine steps in ten among
            20 agents, and 4 or more on about half among 100 (``scripts/track_counts.py``).
        crowd_step_m: how much the cap grows for each track beyond ``crowd_free_tracks``; 0
            (the paper's) keeps it fixed. 0.015 m took paper-100 from 82.0 % to 88.3 % success
            on fresh seeds (docs/experiments.md).
        crowd_max_m: the most the crowd adds to ``d_safe_max_m``.
        contact_inflation: factor on the covariance of a track whose disc touches another
            track's (:func:`contact_tracks`) before it is predicted; 1 (the paper's) leaves every
            covariance as the tracker made it. On paper-100 such tracks have a position NEES
            90th percentile of 17 against the 4.6 of a consistent filter, lone ones 2.4
            (``scripts/track_nees.py``). Off in the paper's profile: 4 on paper-100 seeds
            20-22 gained 25 episodes and lost 27 (docs/experiments.md).
    """

    horizon_steps: int = 30
    dt_s: float = 0.1
    epsilon: float = 0.05
    r_ins_m: float = 0.06
    d_safe_max_m: float = 0.12
    process_noise_q_m2ps3: float = kalman.DEFAULT_PROCESS_NOISE_M2PS3
    crowd_free_tracks: int = 2
    crowd_step_m: float = 0.015
    crowd_max_m: float = 0.03
    contact_inflation: float = 1.0

    def __post_init__(self) -> None:
        require(
            self,
            "uncertainty",
            horizon_steps=NON_NEGATIVE,
            dt_s=POSITIVE,
            epsilon=OPEN_UNIT_INTERVAL,
            r_ins_m=NON_NEGATIVE,
            d_safe_max_m=at_least(self.r_ins_m, "r_ins_m"),
            process_noise_q_m2ps3=NON_NEGATIVE,
            crowd_free_tracks=NON_NEGATIVE,
            crowd_step_m=NON_NEGATIVE,
            crowd_max_m=NON_NEGATIVE,
            contact_inflation=at_least(1.0),
        )


@lru_cache(maxsize=16)
def chi_square_bound(epsilon: float, dof: int = 2) -> float:
    """``k_eps`` with ``P(chi2_dof <= k_eps) = 1 - epsilon`` (5.9915 for 0.05 and 2 dof).

    Cached: ``scipy.stats`` takes longer than the whole safe-distance computation.
    """
    return float(chi2.ppf(1.0 - epsilon, dof))


def safe_distance_cap(n_tracks: int, params: UncertaintyParams) -> float:
    """Upper bound on the safe distance while the robot holds ``n_tracks`` tracks.

    ``d_safe_max_m`` up to ``crowd_free_tracks`` tracks, then ``crowd_step_m`` more for each
    further track, at most ``crowd_max_m`` more. The tracks a robot holds are the agents within
    its sensor range plus those it coasts, so their number grows with the crowd's density
    around it; a dense crowd leaves the robot less time to correct for a prediction gone
    wrong, and detections of agents close together are likelier to be merged or mis-assigned,
    errors the Kalman covariance does not describe.
    """
    extra = params.crowd_step_m * max(n_tracks - params.crowd_free_tracks, 0)
    return params.d_safe_max_m + min(extra, params.crowd_max_m)


def contact_tracks(tracks: np.ndarray) -> npt.NDArray[np.bool_]:
    """Which tracks touch another: centres closer than the sum of the two radii.

    Two agents that close stand in one blob of the scan, or one hides part of the other, and
    a detection of either may be pulled toward the other: errors the Kalman covariance does not
    contain. A track whose position is not finite touches nothing.
    """
    n = len(tracks)
    if n < 2:
        return np.zeros(n, dtype=bool)
    gap = np.hypot(
        tracks["x"][:, None] - tracks["x"][None], tracks["y"][:, None] - tracks["y"][None]
    )
    reach = tracks["radius"][:, None] + tracks["radius"][None]
    with np.errstate(invalid="ignore"):
        touching = gap < reach
    np.fill_diagonal(touching, False)
    return np.asarray(touching.any(axis=1))


def robust_safe_distances(
    tracks: np.ndarray, params: UncertaintyParams, stamp_s: float
) -> SafeDistances:
    """Robust safe distance of every track at every horizon step (algorithm 2).

    Args:
        tracks: a :data:`~hdagap_msgs_py.types.TRACK_DTYPE` table; ``cov`` is each track's
            state covariance at ``stamp_s``.
        params: uncertainty parameters.
        stamp_s: time of the tracks, which is step 0.

    Returns:
        ``d_safe_m[j, i]`` for steps ``i = 0..N`` and the replan step.
    """
    n_steps = params.horizon_steps
    if len(tracks) == 0:
        return SafeDistances.empty(stamp_s, params.dt_s, n_steps)
    t = params.dt_s * np.arange(n_steps + 1, dtype=float)
    f = kalman.transition_matrix(t)
    cov = tracks["cov"]
    if params.contact_inflation != 1.0:
        scale = np.where(contact_tracks(tracks), params.contact_inflation, 1.0)
        cov = cov * scale[:, None, None]
    # (tracks, steps, 4, 4): Sigma_i = F(t_i) Sigma_0 F(t_i)^T + Q(t_i).
    with np.errstate(invalid="ignore"):
        sigma = (
            f[None] @ cov[:, None] @ np.swapaxes(f, -1, -2)[None]
            + kalman.process_noise(t, params.process_noise_q_m2ps3)[None]
        )
        spread = position_bound_m(sigma[..., :2, :2], chi_square_bound(params.epsilon))
    # A covariance that is not finite bounds nothing: such a track gets the upper bound, and
    # asks for a replan at once.
    uncapped = np.where(np.isfinite(spread), params.r_ins_m + spread, np.inf)
    cap = safe_distance_cap(len(tracks), params)
    reached = np.any(uncapped >= cap, axis=0)
    replan_step = int(np.argmax(reached)) if np.any(reached) else n_steps
    return SafeDistances(
        stamp_s=stamp_s,
        dt_s=params.dt_s,
        track_ids=tracks["id"].astype(np.uint32),
        d_safe_m=np.minimum(uncapped, cap),
        replan_step=replan_step,
    )


def position_bound_m(position_cov_m2: np.ndarray, k_eps: float) -> np.ndarray:
    """``sum_n sqrt(k_eps lambda_n)`` for symmetric (..., 2, 2) position covariances."""
    # Clipped at 0: rounding can leave the smaller eigenvalue of a singular matrix at -1e-20.
    lam = np.maximum(kalman.eigenvalues_2x2(position_cov_m2), 0.0)
    return np.sqrt(k_eps * lam).sum(axis=-1)
