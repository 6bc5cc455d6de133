"""Robust safe distances: chi-square bound, covariance propagation, capping and replan step."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy.stats import chi2

from hdagap_msgs_py.types import TRACK_DTYPE
from hdagap_tracking.tracker import MultiTargetTracker
from hdagap_tracking.uncertainty import (
    UncertaintyParams,
    chi_square_bound,
    contact_tracks,
    robust_safe_distances,
    safe_distance_cap,
)

K_EPS = -2.0 * math.log(0.05)
"""The 95 % quantile of chi-square with 2 dof in closed form (its CDF is 1 - exp(-x / 2))."""


def track_table(covs: list[np.ndarray] | np.ndarray, first_id: int = 7) -> np.ndarray:
    tracks = np.zeros(len(covs), dtype=TRACK_DTYPE)
    tracks["id"] = np.arange(first_id, first_id + len(covs))
    tracks["x"] = 0.1 * np.arange(len(covs))
    tracks["vx"] = 0.01
    tracks["radius"] = 0.05
    tracks["cov"] = covs
    return tracks


def per_axis_cov(
    pos_sd: tuple[float, float], vel_sd: tuple[float, float], corr: tuple[float, float]
) -> np.ndarray:
    """State covariance with independent axes, position-velocity correlation ``corr`` per axis."""
    cov = np.zeros((4, 4))
    for axis in (0, 1):
        p, v = axis, axis + 2
        cov[p, p], cov[v, v] = pos_sd[axis] ** 2, vel_sd[axis] ** 2
        cov[p, v] = cov[v, p] = corr[axis] * pos_sd[axis] * vel_sd[axis]
    return cov


def rotated(cov: np.ndarray, angle_rad: float) -> np.ndarray:
    """The same covariance with both position and velocity rotated by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    rot = np.kron(np.eye(2), np.array([[c, -s], [s, c]]))
    return rot @ cov @ rot.T


def simulate_noise(
    q: float, dt_s: float, steps: int, n: int, rng: np.random.Generator
) -> np.ndarray:
    """(steps + 1, n, 2) position displacements of agents driven by white acceleration.

    Spectral density ``q`` is approximated by piecewise-constant acceleration over 10 sub-steps
    a step (variance ``q / h`` per sub-step ``h``), independently of the module's ``Q``.
    """
    substeps = 10
    h = dt_s / substeps
    pos, vel = np.zeros((n, 2)), np.zeros((n, 2))
    out = [pos.copy()]
    for _ in range(steps):
        for a in rng.normal(0.0, math.sqrt(q / h), (substeps, n, 2)):
            pos += vel * h + 0.5 * a * h**2
            vel += a * h
        out.append(pos.copy())
    return np.array(out)


def position_errors(
    cov0: np.ndarray, noise: np.ndarray, dt_s: float, rng: np.random.Generator
) -> np.ndarray:
    """(steps + 1, n) distances of agents from their constant-velocity predictions.

    The initial error is drawn from ``cov0``; ``noise`` comes from :func:`simulate_noise`.
    """
    steps, n = noise.shape[0] - 1, noise.shape[1]
    e0 = rng.multivariate_normal(np.zeros(4), cov0, size=n)
    t = dt_s * np.arange(steps + 1)[:, None, None]
    return np.linalg.norm(e0[None, :, :2] + t * e0[None, :, 2:] + noise, axis=2)


COVARIANCES = {
    "isotropic": per_axis_cov((0.003, 0.003), (0.003, 0.003), (0.5, 0.5)),
    "anisotropic": rotated(per_axis_cov((0.008, 0.001), (0.001, 0.006), (0.3, 0.7)), 0.6),
    "fresh-track": per_axis_cov((0.002, 0.002), (0.012, 0.012), (0.6, 0.6)),
    "line-like": rotated(per_axis_cov((0.006, 1e-7), (0.004, 1e-7), (0.9, 0.0)), -1.1),
}


@pytest.mark.parametrize("q", [1e-5, 1e-4])
def test_monte_carlo_coverage_of_the_bound(q: float) -> None:
    rng = np.random.default_rng(int(q * 1e6))
    prm = UncertaintyParams(d_safe_max_m=10.0, process_noise_q_m2ps3=q)
    names = list(COVARIANCES)
    safe = robust_safe_distances(track_table([COVARIANCES[k] for k in names]), prm, 0.0)
    assert safe.d_safe_m.shape == (len(names), prm.horizon_steps + 1)
    n = 10000
    margin = 4 * math.sqrt(prm.epsilon * (1 - prm.epsilon) / n)
    noise = simulate_noise(q, prm.dt_s, prm.horizon_steps, n, rng)
    for j, name in enumerate(names):
        dist = position_errors(COVARIANCES[name], noise, prm.dt_s, rng)
        bound = safe.d_safe_m[j] - prm.r_ins_m
        outside = np.mean(dist > bound[:, None], axis=1)
        assert np.all(outside <= prm.epsilon + margin), (name, outside.max())
        # Not absurdly conservative either: the (1 - eps) quantile of |error| is at least that
        # of its projection on the major axis, 1.96 sqrt(lambda_1), and the bound is at most
        # 2 sqrt(k_eps lambda_1), a ratio of 0.40.
        quantile = np.quantile(dist, 1 - prm.epsilon, axis=1)
        assert np.all(quantile >= 0.38 * bound), (name, np.min(quantile / bound))
        if name in ("isotropic", "fresh-track"):
            # lambda_1 = lambda_2: the disc of radius sqrt(k_eps lambda) (half the bound) holds
            # exactly 1 - eps.
            half_outside = np.mean(dist > 0.5 * bound[:, None], axis=1)
            np.testing.assert_allclose(half_outside, prm.epsilon, atol=margin)


def test_capped_values_are_skipped_but_uncapped_ones_still_cover() -> None:
    rng = np.random.default_rng(2)
    prm = UncertaintyParams()
    cov = COVARIANCES["fresh-track"]
    safe = robust_safe_distances(track_table([cov]), prm, 0.0)
    capped = safe.d_safe_m[0] >= prm.d_safe_max_m
    assert 0 < np.count_nonzero(capped) < prm.horizon_steps
    noise = simulate_noise(prm.process_noise_q_m2ps3, prm.dt_s, prm.horizon_steps, 10000, rng)
    dist = position_errors(cov, noise, prm.dt_s, rng)[~capped]
    outside = np.mean(dist > (safe.d_safe_m[0, ~capped] - prm.r_ins_m)[:, None], axis=1)
    assert np.all(outside <= prm.epsilon)


@pytest.mark.parametrize("epsilon", [0.05, 0.01, 0.2])
def test_chi_square_bound(epsilon: float) -> None:
    assert chi_square_bound(epsilon) == pytest.approx(-2 * math.log(epsilon), rel=1e-12)
    assert chi_square_bound(epsilon) == pytest.approx(chi2.ppf(1 - epsilon, 2), rel=1e-12)
    assert chi_square_bound(epsilon, 3) == pytest.approx(chi2.ppf(1 - epsilon, 3), rel=1e-12)


def test_k_eps_of_the_paper() -> None:
    assert chi_square_bound(0.05) == pytest.approx(5.9915, abs=5e-5)
    assert chi_square_bound(0.05) == pytest.approx(chi2.ppf(0.95, 2), rel=1e-12)


@pytest.mark.parametrize("epsilon", [0.05, 0.01])
def test_closed_form_without_process_noise(epsilon: float) -> None:
    # q = 0, isotropic, uncorrelated: Sigma_pos(t) = (sp^2 + sv^2 t^2) I, bound 2 sqrt(k var).
    # The paper's fixed cap (no crowd term), so that the closed form holds for three tracks.
    prm = UncertaintyParams(
        epsilon=epsilon, process_noise_q_m2ps3=0.0, d_safe_max_m=0.12, crowd_step_m=0.0
    )
    pos_sd = np.array([0.001, 0.004, 0.002])
    vel_sd = np.array([0.002, 0.0, 0.01])
    covs = [per_axis_cov((p, p), (v, v), (0.0, 0.0)) for p, v in zip(pos_sd, vel_sd, strict=True)]
    safe = robust_safe_distances(track_table(covs), prm, 12.5)
    t = prm.dt_s * np.arange(prm.horizon_steps + 1)
    k = -2 * math.log(epsilon)
    var = pos_sd[:, None] ** 2 + vel_sd[:, None] ** 2 * t[None] ** 2
    expected = np.minimum(prm.r_ins_m + 2 * np.sqrt(k * var), prm.d_safe_max_m)
    np.testing.assert_allclose(safe.d_safe_m, expected, rtol=1e-12)


def test_bound_uses_the_eigenvalues_of_the_position_block() -> None:
    # A static, anisotropic position uncertainty: sqrt(k) (sqrt(a) + sqrt(b)) at every step,
    # however the ellipse is turned.
    prm = UncertaintyParams(process_noise_q_m2ps3=0.0)
    a = 0.006**2
    angles = np.linspace(0.0, math.pi, 24, endpoint=False)
    for b in (0.0005**2, 0.0):  # also singular: a line segment
        base = per_axis_cov((math.sqrt(a), math.sqrt(b)), (0.0, 0.0), (0.0, 0.0))
        safe = robust_safe_distances(track_table([rotated(base, r) for r in angles]), prm, 0.0)
        expected = prm.r_ins_m + math.sqrt(K_EPS) * (math.sqrt(a) + math.sqrt(b))
        np.testing.assert_allclose(safe.d_safe_m, expected, rtol=1e-7)
    assert safe.replan_step == prm.horizon_steps


def tracker_covariances() -> np.ndarray:
    """Covariances of real tracks: fresh, converged, coasting, with anisotropic detections."""
    rng = np.random.default_rng(3)
    tracker = MultiTargetTracker()
    truth = np.array([[0.1, 0.0], [0.0, -0.12], [0.5, 0.5]])
    vel = np.array([[0.01, -0.02], [-0.005, 0.015], [0.02, 0.02]])
    covs = []
    for k in range(40):
        angle = rng.uniform(0, math.pi)
        r = np.array([rotated(np.diag([0.004**2, 0.001**2, 0, 0]), angle)[:2, :2]] * 3)
        z = truth + vel * k * 0.1 + rng.multivariate_normal(np.zeros(2), r[0], size=3)
        visible = slice(None) if k < 30 else slice(0, 2)  # the third goes out of range
        tracker.update(z[visible], k * 0.1, np.zeros(2), 0.3, detection_cov_m2=r[visible])
        if k in (2, 5, 20, 39):
            covs.extend(tracker.tracks()["cov"])
    return np.array(covs)


def test_safe_distance_grows_within_bounds_on_tracker_covariances() -> None:
    covs = tracker_covariances()
    assert len(covs) == 12
    prm = UncertaintyParams()
    safe = robust_safe_distances(track_table(covs), prm, 0.0)
    d = safe.d_safe_m
    # Twelve tracks: the default crowd term raises the cap to its maximum.
    cap = safe_distance_cap(len(covs), prm)
    assert cap == pytest.approx(prm.d_safe_max_m + prm.crowd_max_m)
    assert np.all(np.diff(d, axis=1) >= -1e-15)
    assert np.all(d >= prm.r_ins_m)
    assert np.all(d <= cap)
    # Both ends of the range occur: converged tracks stay below the cap, fresh ones reach it.
    assert np.any(d[:, -1] < cap)
    assert np.any(d[:, -1] == cap)
    # More process noise never shrinks it; at step 0 it changes nothing.
    noisier = robust_safe_distances(
        track_table(covs), UncertaintyParams(process_noise_q_m2ps3=1e-4), 0.0
    ).d_safe_m
    assert np.all(noisier >= d)
    np.testing.assert_array_equal(noisier[:, 0], d[:, 0])


def expected_cap_step(pos_sd: float, vel_sd: float, prm: UncertaintyParams) -> float:
    """Horizon step (as a real number) where, with q = 0, ``r_ins + 2 sqrt(k var)`` hits the cap."""
    b2 = ((prm.d_safe_max_m - prm.r_ins_m) / (2 * math.sqrt(K_EPS))) ** 2
    return math.sqrt(max(b2 - pos_sd**2, 0.0)) / vel_sd / prm.dt_s if vel_sd > 0 else math.inf


def test_replan_step_is_the_first_step_some_track_reaches_the_cap() -> None:
    # The paper's fixed cap: the same for the three tracks and for fewer.
    prm = UncertaintyParams(process_noise_q_m2ps3=0.0, crowd_step_m=0.0)
    sds = [(0.005, 0.01), (0.003, 0.006), (0.002, 0.002)]
    real_steps = [expected_cap_step(p, v, prm) for p, v in sds]
    # 11.2, 19.7 and never within 30 steps: none near a step boundary.
    assert 11 < real_steps[0] < 11.5 and 19.5 < real_steps[1] < 20 and real_steps[2] > 30
    covs = [per_axis_cov((p, p), (v, v), (0.0, 0.0)) for p, v in sds]
    safe = robust_safe_distances(track_table(covs), prm, 0.0)
    assert safe.replan_step == 12
    # The cap holds from the first capped step on, and only from there.
    first = [int(np.argmax(row >= prm.d_safe_max_m)) for row in safe.d_safe_m[:2]]
    assert first == [12, 20]
    assert np.all(safe.d_safe_m[0, 12:] == prm.d_safe_max_m)
    assert np.all(safe.d_safe_m[0, :12] < prm.d_safe_max_m)
    assert np.all(safe.d_safe_m[2] < prm.d_safe_max_m)
    # Order does not matter; without the fast track the second decides.
    assert robust_safe_distances(track_table(covs[::-1]), prm, 0.0).replan_step == 12
    assert robust_safe_distances(track_table(covs[1:]), prm, 0.0).replan_step == 20
    # Never reached within the horizon: replan after all of it.
    assert robust_safe_distances(track_table(covs[2:]), prm, 0.0).replan_step == 30
    short = UncertaintyParams(horizon_steps=10, process_noise_q_m2ps3=0.0, crowd_step_m=0.0)
    assert robust_safe_distances(track_table(covs), short, 0.0).replan_step == 10


def test_track_already_at_the_cap_asks_for_an_immediate_replan() -> None:
    prm = UncertaintyParams()
    covs = [per_axis_cov((0.002, 0.002), (0.001, 0.001), (0.0, 0.0))]
    covs.append(per_axis_cov((0.03, 0.002), (0.001, 0.001), (0.0, 0.0)))
    safe = robust_safe_distances(track_table(covs), prm, 0.0)
    assert safe.replan_step == 0
    np.testing.assert_array_equal(safe.d_safe_m[1], prm.d_safe_max_m)


def test_cap_grows_with_the_tracks_held_beyond_the_free_ones_up_to_its_maximum() -> None:
    prm = UncertaintyParams(crowd_free_tracks=2, crowd_step_m=0.015, crowd_max_m=0.03)
    caps = [safe_distance_cap(n, prm) for n in range(7)]
    np.testing.assert_allclose(caps, [0.12, 0.12, 0.12, 0.135, 0.15, 0.15, 0.15])
    # The default is this; crowd_step_m 0 is the paper's fixed cap, whatever the crowd.
    assert [safe_distance_cap(n, UncertaintyParams()) for n in range(7)] == caps
    assert safe_distance_cap(100, UncertaintyParams(crowd_step_m=0.0)) == 0.12


def test_crowded_tracks_share_the_larger_cap_and_replan_later() -> None:
    crowd = UncertaintyParams(process_noise_q_m2ps3=0.0, crowd_step_m=0.015)
    fixed = UncertaintyParams(process_noise_q_m2ps3=0.0, crowd_step_m=0.0)
    # A fresh track (reaches 0.12 m at step 12, 0.15 m later) among well-tracked ones.
    covs = [per_axis_cov((0.005, 0.005), (0.01, 0.01), (0.0, 0.0))]
    covs += [per_axis_cov((0.002, 0.002), (0.001, 0.001), (0.0, 0.0))] * 4
    few = robust_safe_distances(track_table(covs[:2]), crowd, 0.0)
    many = robust_safe_distances(track_table(covs), crowd, 0.0)
    # Two tracks are free: the fixed cap and its replan step.
    alone = robust_safe_distances(track_table(covs[:2]), fixed, 0.0)
    np.testing.assert_array_equal(few.d_safe_m, alone.d_safe_m)
    assert few.replan_step == alone.replan_step == 12
    # Five tracks: the cap is 0.15 m for every track, and the fresh one reaches it later.
    assert many.d_safe_m.max() == pytest.approx(0.15)
    assert np.all(many.d_safe_m <= 0.15 + 1e-12)
    assert many.replan_step > few.replan_step
    np.testing.assert_array_equal(many.d_safe_m[0, :12], few.d_safe_m[0, :12])
    assert np.all(many.d_safe_m[0, 12:] > few.d_safe_m[0, 12:] - 1e-15)
    assert many.d_safe_m[0, -1] > few.d_safe_m[0, -1]


def test_contact_tracks_are_those_whose_discs_touch() -> None:
    tracks = track_table(np.repeat(np.eye(4)[None] * 1e-6, 6, axis=0))
    # 0 and 1 overlap (0.08 m < 0.05 + 0.05); 2 is exactly two radii from 1: touching needs less;
    # 3 is small and near 4, which is large; 5 is not finite and touches nothing.
    tracks["x"] = [0.0, 0.08, 0.08, 0.5, 0.62, np.nan]
    tracks["y"] = [0.0, 0.0, 0.1, 0.0, 0.0, 0.1]
    tracks["radius"] = [0.05, 0.05, 0.05, 0.02, 0.11, 0.05]
    assert contact_tracks(tracks).tolist() == [True, True, False, True, True, False]
    assert contact_tracks(tracks[:1]).tolist() == [False]
    assert contact_tracks(tracks[:0]).tolist() == []


def test_contact_inflation_widens_only_the_touching_tracks() -> None:
    cov = per_axis_cov((0.002, 0.002), (0.003, 0.003), (0.3, 0.3))
    tracks = track_table([cov] * 3)
    tracks["x"] = [0.0, 0.07, 0.4]  # 0 and 1 touch, 2 stands alone
    plain = robust_safe_distances(tracks, UncertaintyParams(), 0.0)
    widened = robust_safe_distances(tracks, UncertaintyParams(contact_inflation=4.0), 0.0)
    # The lone track is as before; a touching one is what a covariance four times as large
    # gives (up to the same cap), i.e. its uncapped spread doubles.
    np.testing.assert_array_equal(widened.d_safe_m[2], plain.d_safe_m[2])
    wide = track_table([4.0 * cov])
    wide["x"] = 5.0
    expected = robust_safe_distances(
        wide, UncertaintyParams(crowd_free_tracks=0, crowd_step_m=0.0, d_safe_max_m=0.135), 0.0
    )
    np.testing.assert_allclose(widened.d_safe_m[0], expected.d_safe_m[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(widened.d_safe_m[1], expected.d_safe_m[0], rtol=0, atol=1e-15)
    spread_plain = plain.d_safe_m[0, 0] - UncertaintyParams().r_ins_m
    spread_wide = widened.d_safe_m[0, 0] - UncertaintyParams().r_ins_m
    assert spread_wide == pytest.approx(2.0 * spread_plain)
    # Reaching the cap sooner, the touching tracks ask for an earlier replan.
    assert widened.replan_step < plain.replan_step
    # A factor of 1 is the paper's: every covariance as the tracker made it.
    assert UncertaintyParams().contact_inflation == 1.0


def test_output_carries_the_tracks_and_the_time() -> None:
    covs = tracker_covariances()[:4]
    tracks = track_table(covs, first_id=41)
    tracks["id"] = [41, 3, 99, 5]
    prm = UncertaintyParams(horizon_steps=0, dt_s=0.25)
    safe = robust_safe_distances(tracks, prm, 17.5)
    assert safe.stamp_s == 17.5 and safe.dt_s == 0.25
    assert safe.track_ids.dtype == np.uint32
    assert safe.track_ids.tolist() == [41, 3, 99, 5]
    assert safe.d_safe_m.shape == (4, 1)
    # Rows follow the tracks.
    single = robust_safe_distances(tracks[2:3], prm, 17.5)
    np.testing.assert_array_equal(single.d_safe_m[0], safe.d_safe_m[2])


def test_no_tracks_give_empty_safe_distances() -> None:
    prm = UncertaintyParams(horizon_steps=25, dt_s=0.2)
    safe = robust_safe_distances(np.zeros(0, dtype=TRACK_DTYPE), prm, 3.0)
    assert safe.stamp_s == 3.0 and safe.dt_s == 0.2
    assert safe.track_ids.shape == (0,) and safe.track_ids.dtype == np.uint32
    assert safe.d_safe_m.shape == (0, 26)
    assert safe.replan_step == 25


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("horizon_steps", -1),
        ("dt_s", 0.0),
        ("dt_s", -0.1),
        ("epsilon", 0.0),
        ("epsilon", 1.0),
        ("r_ins_m", -0.01),
        ("d_safe_max_m", 0.059),
        ("process_noise_q_m2ps3", -1e-9),
        ("crowd_free_tracks", -1),
        ("crowd_step_m", -0.01),
        ("crowd_max_m", -0.01),
        ("contact_inflation", 0.5),
    ],
)
def test_invalid_parameters_are_rejected(field: str, value: float) -> None:
    # The message names the offending field, its bound and its value.
    with pytest.raises(ValueError, match=rf"parameter\(s\): {re.escape(field)} must be .*, got "):
        UncertaintyParams(**{field: value})


def test_non_finite_covariance_gets_the_upper_bound_and_a_replan() -> None:
    params = UncertaintyParams(horizon_steps=35, dt_s=0.1)
    covs = np.repeat(np.eye(4)[None] * 1e-6, 3, axis=0)
    covs[1, 0, 0] = np.nan
    covs[2, 2, 2] = np.inf
    safe = robust_safe_distances(track_table(covs), params, 0.0)
    assert np.isfinite(safe.d_safe_m).all()
    cap = safe_distance_cap(3, params)
    np.testing.assert_array_equal(safe.d_safe_m[1:], cap)
    assert safe.d_safe_m[0, 0] < params.d_safe_max_m
    assert safe.replan_step == 0
