"""Constant-velocity Kalman filter: closed forms of F and Q, predict/update against filterpy."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from hdagap_tracking import kalman

H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


def random_spd(rng: np.random.Generator, n: int, scales: np.ndarray) -> np.ndarray:
    """A random symmetric positive definite (n, n) matrix with standard deviations ~``scales``."""
    a = rng.normal(size=(n, n))
    corr = a @ a.T + n * np.eye(n)
    d = scales / np.sqrt(np.diag(corr))
    return corr * d[:, None] * d[None, :]


def white_acceleration_q(dt_s: float, q: float) -> np.ndarray:
    """``Q(dt)`` written out independently, state order [x, y, vx, vy]."""
    block = q * np.array([[dt_s**3 / 3, dt_s**2 / 2], [dt_s**2 / 2, dt_s]])
    return np.kron(block, np.eye(2))


def test_transition_and_noise_are_the_textbook_matrices() -> None:
    dt, q = 0.37, 2.5e-4
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    np.testing.assert_array_equal(kalman.transition_matrix(dt), f)
    np.testing.assert_allclose(kalman.process_noise(dt, q), white_acceleration_q(dt, q), rtol=1e-14)
    np.testing.assert_array_equal(kalman.transition_matrix(0.0), np.eye(4))
    np.testing.assert_array_equal(kalman.process_noise(0.0, q), np.zeros((4, 4)))


def test_matrices_vectorise_over_steps() -> None:
    dts = np.array([[0.0, 0.1, 0.25], [1.0, 2.0, 3.5]])
    q = 1e-5
    f, qq = kalman.transition_matrix(dts), kalman.process_noise(dts, q)
    assert f.shape == qq.shape == (2, 3, 4, 4)
    for idx in np.ndindex(dts.shape):
        np.testing.assert_array_equal(f[idx], kalman.transition_matrix(float(dts[idx])))
        np.testing.assert_allclose(qq[idx], white_acceleration_q(float(dts[idx]), q), rtol=1e-14)


@pytest.mark.parametrize(("a", "b"), [(0.1, 0.1), (0.05, 0.3), (1.7, 0.02), (2.0, 1.0)])
def test_transition_composes_and_noise_accumulates(a: float, b: float) -> None:
    q = 3e-5
    fa, fb, fab = (kalman.transition_matrix(t) for t in (a, b, a + b))
    qa, qb, qab = (kalman.process_noise(t, q) for t in (a, b, a + b))
    np.testing.assert_allclose(fa @ fb, fab, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(fa @ qb @ fa.T + qa, qab, rtol=1e-12, atol=1e-20)


def test_noise_is_integrated_white_acceleration() -> None:
    # Q(t) = q int_0^t F(s) G G^T F(s)^T ds with G = [0, I]: check by the midpoint rule.
    t, q, n = 1.3, 4e-5, 4000
    g = np.vstack([np.zeros((2, 2)), np.eye(2)])
    s = (np.arange(n) + 0.5) * (t / n)
    fg = kalman.transition_matrix(s) @ g
    integral = q * (t / n) * np.sum(fg @ np.swapaxes(fg, 1, 2), axis=0)
    np.testing.assert_allclose(kalman.process_noise(t, q), integral, rtol=1e-6)


def test_predict_update_match_filterpy() -> None:
    rng = np.random.default_rng(11)
    n_tracks, n_steps, q = 3, 40, 2e-5
    x = rng.normal(0.0, [0.2, 0.2, 0.02, 0.02], size=(n_tracks, 4))
    p = np.stack([random_spd(rng, 4, np.array([5e-3, 4e-3, 2e-2, 1e-2])) for _ in range(n_tracks)])
    filters = []
    for j in range(n_tracks):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = x[j].reshape(4, 1).copy()
        kf.P = p[j].copy()
        kf.H = H.copy()
        filters.append(kf)
    for _ in range(n_steps):
        dt = float(rng.uniform(0.01, 0.5))
        x, p = kalman.predict(x, p, dt, q)
        for kf in filters:
            kf.predict(F=kalman.transition_matrix(dt), Q=white_acceleration_q(dt, q))
        z = x[:, :2] + rng.normal(0.0, 0.004, size=(n_tracks, 2))
        r = np.stack([random_spd(rng, 2, np.array([3e-3, 2e-3])) for _ in range(n_tracks)])
        x, p = kalman.update(x, p, z, r)
        for j, kf in enumerate(filters):
            kf.update(z[j].reshape(2, 1), R=r[j])
        for j, kf in enumerate(filters):
            np.testing.assert_allclose(x[j], kf.x.ravel(), rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(p[j], kf.P, rtol=1e-9, atol=1e-15)


def test_update_broadcasts_one_measurement_covariance() -> None:
    rng = np.random.default_rng(12)
    x = rng.normal(size=(4, 4))
    p = np.stack([random_spd(rng, 4, np.full(4, 0.01)) for _ in range(4)])
    z = rng.normal(size=(4, 2))
    r = random_spd(rng, 2, np.array([0.003, 0.005]))
    shared = kalman.update(x, p, z, r)
    tiled = kalman.update(x, p, z, np.broadcast_to(r, (4, 2, 2)))
    np.testing.assert_allclose(shared[0], tiled[0], rtol=1e-13)
    np.testing.assert_allclose(shared[1], tiled[1], rtol=1e-13)


def test_covariance_stays_symmetric_positive_definite() -> None:
    rng = np.random.default_rng(13)
    x = np.zeros((1, 4))
    p = np.diag([1e-4, 1e-4, 1e-2, 1e-2])[None]
    # Very precise measurements stress the update's numerics.
    for _ in range(500):
        x, p = kalman.predict(x, p, float(rng.uniform(0.0, 0.2)), 1e-7)
        x, p = kalman.update(x, p, rng.normal(0.0, 1e-6, (1, 2)), 1e-12 * np.eye(2)[None])
        np.testing.assert_allclose(p[0], p[0].T, rtol=0, atol=1e-14 * np.abs(p).max())
        assert np.all(np.linalg.eigvalsh(p[0]) > 0)


def test_filter_is_consistent_on_its_own_model() -> None:
    # Truth drawn from the model itself: the normalised estimation error squared of the
    # 4-dof state must average 4 (and the innovation's 2).
    rng = np.random.default_rng(14)
    n, dt, q, sigma = 2000, 0.1, 1e-5, 0.003
    chol_q = np.linalg.cholesky(white_acceleration_q(dt, q))
    p0 = np.diag([sigma**2, sigma**2, 0.025**2, 0.025**2])
    truth = rng.multivariate_normal(np.zeros(4), p0, size=n)
    x, p = np.zeros((n, 4)), np.broadcast_to(p0, (n, 4, 4)).copy()
    r = sigma**2 * np.eye(2)
    nees, nis = [], []
    for _ in range(20):
        truth = truth @ kalman.transition_matrix(dt).T + rng.normal(size=(n, 4)) @ chol_q.T
        x, p = kalman.predict(x, p, dt, q)
        z = truth[:, :2] + rng.normal(0.0, sigma, (n, 2))
        innovation = z - x[:, :2]
        nis.append(
            np.einsum("ni,nij,nj->n", innovation, np.linalg.inv(p[:, :2, :2] + r), innovation)
        )
        x, p = kalman.update(x, p, z, r)
        e = truth - x
        nees.append(np.einsum("ni,nij,nj->n", e, np.linalg.inv(p), e))
    # Standard errors: sqrt(8 / n) = 0.063 and sqrt(4 / n) = 0.045 per step.
    assert np.all(np.abs(np.mean(nees, axis=1) - 4.0) < 0.28)
    assert np.all(np.abs(np.mean(nis, axis=1) - 2.0) < 0.2)


def test_eigenvalues_2x2_match_numpy() -> None:
    rng = np.random.default_rng(15)
    a = rng.normal(size=(3, 50, 2, 2)) * rng.uniform(1e-4, 1.0, size=(3, 50, 1, 1))
    m = a @ np.swapaxes(a, -1, -2)
    m[0, 0] = np.diag([2.0, 2.0])  # repeated
    m[0, 1] = np.array([[1.0, 1.0], [1.0, 1.0]])  # singular
    m[0, 2] = np.diag([1e-6, 3.0])  # largest on the second axis
    m[0, 3] = np.array([[2.0, -1.5], [-1.5, 2.0]])  # negative correlation
    m[1] = -m[1]  # negative semidefinite
    m[2] = a[2] + np.swapaxes(a[2], -1, -2)  # mostly indefinite
    lam = kalman.eigenvalues_2x2(m)
    assert lam.shape == (3, 50, 2)
    expected = np.linalg.eigvalsh(m)[..., ::-1]
    scale = np.abs(m).max(axis=(-1, -2))[..., None]
    assert np.all(np.abs(lam - expected) <= 1e-12 * scale)
    assert np.all(lam[..., 0] >= lam[..., 1])
