"""Constant-velocity Kalman filter, vectorised over tracks (paper section II: agent estimation).

State ``s = [x, y, vx, vy]`` in ``odom`` (m, m/s); the measurement is the detected centre
``z = H s + v``, ``H = [I 0]``, ``v ~ N(0, R)``. Over a step ``dt`` the agent moves at constant
velocity driven by continuous white-noise acceleration of power spectral density ``q`` per axis
(m^2/s^3):

    s' = F s + w,   F = [[I, dt I], [0, I]],
    w ~ N(0, Q),    Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]].

``q`` is how fast the model forgets velocity: after ``t`` seconds without measurements the
velocity variance has grown by ``q t`` and the position variance by ``q t^3 / 3``. The paper's
agents move at exactly constant velocity, so ``q`` only has to absorb what the model leaves out
(detection biases of a few mm that persist over several scans, merged detections while agents
overlap); :data:`DEFAULT_PROCESS_NOISE_M2PS3` was tuned in simulation for consistent NEES.

Because the noise is continuous, discretisation is exact for any step: two steps of ``dt``
equal one of ``2 dt``, ``F(a) F(b) = F(a + b)`` and ``F(a) Q(b) F(a)^T + Q(a) = Q(a + b)``.
The uncertainty analysis (:mod:`hdagap_tracking.uncertainty`) relies on this.

The update uses Joseph's form ``P = (I - K H) P (I - K H)^T + K R K^T``, which keeps ``P``
symmetric positive definite (and matches ``filterpy.kalman.KalmanFilter``).
"""

from __future__ import annotations

import numpy as np

from hdagap_msgs_py.types import FloatArray

DEFAULT_PROCESS_NOISE_M2PS3 = 1e-5
"""Default ``q``: velocity variance grows by (3.2 mm/s)^2 per second without measurements.

Tuned on the paper's scenario (50 agents, robot at 0.02 m/s, detections from simulated scans):
tracks with at least 20 updates have a 4-dof NEES of mean 3.6 with 94 % below the 95 %
chi-square bound; 2e-6 gave a mean of 4.9 (overconfident while agents overlap), 3e-5 a mean of
3.2 at 20 % more velocity error."""

MEASUREMENT_MATRIX = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
"""``H``: the detector measures the centre."""


def transition_matrix(dt_s: float | FloatArray) -> FloatArray:
    """``F(dt)``, shape (4, 4), or (..., 4, 4) for an array of steps."""
    dt = np.asarray(dt_s, dtype=float)
    f = np.broadcast_to(np.eye(4), (*dt.shape, 4, 4)).copy()
    f[..., 0, 2] = dt
    f[..., 1, 3] = dt
    return f


def process_noise(dt_s: float | FloatArray, q_m2ps3: float) -> FloatArray:
    """``Q(dt)`` of white-noise acceleration, shape (4, 4), or (..., 4, 4) for an array."""
    dt = np.asarray(dt_s, dtype=float)
    q = np.zeros((*dt.shape, 4, 4))
    # Each axis independently: [[dt^3/3, dt^2/2], [dt^2/2, dt]] on (position, velocity).
    for axis in (0, 1):
        pos, vel = axis, axis + 2
        q[..., pos, pos] = q_m2ps3 * dt**3 / 3
        q[..., pos, vel] = q[..., vel, pos] = q_m2ps3 * dt**2 / 2
        q[..., vel, vel] = q_m2ps3 * dt
    return q


def predict(
    x: FloatArray, p: FloatArray, dt_s: float, q_m2ps3: float
) -> tuple[FloatArray, FloatArray]:
    """Predict states ``dt_s`` ahead: ``x' = F x``, ``P' = F P F^T + Q``.

    Args:
        x: (n, 4) states.
        p: (n, 4, 4) covariances.
        dt_s: time step (>= 0).
        q_m2ps3: process noise spectral density.

    Returns:
        The predicted ``(x, P)``.
    """
    f = transition_matrix(dt_s)
    return x @ f.T, f @ p @ f.T + process_noise(dt_s, q_m2ps3)


def update(
    x: FloatArray, p: FloatArray, z: FloatArray, r: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Correct states with centre measurements.

    Args:
        x: (n, 4) predicted states.
        p: (n, 4, 4) predicted covariances.
        z: (n, 2) measured centres.
        r: (n, 2, 2) or (2, 2) measurement covariances.

    Returns:
        The corrected ``(x, P)``.
    """
    h = MEASUREMENT_MATRIX
    s = p[:, :2, :2] + r
    k = p[:, :, :2] @ np.linalg.inv(s)
    x_new = x + np.einsum("nij,nj->ni", k, z - x[:, :2])
    i_kh = np.eye(4) - k @ h
    p_new = i_kh @ p @ np.swapaxes(i_kh, 1, 2) + k @ r @ np.swapaxes(k, 1, 2)
    return x_new, p_new


def eigenvalues_2x2(m: FloatArray) -> FloatArray:
    """Eigenvalues, largest first, of symmetric (..., 2, 2) matrices (e.g. position blocks).

    Closed form: ``[[a, b], [b, c]]`` has ``(a + c) / 2 +- hypot((a - c) / 2, b)``.
    """
    a, c = m[..., 0, 0], m[..., 1, 1]
    b = 0.5 * (m[..., 0, 1] + m[..., 1, 0])
    mean = 0.5 * (a + c)
    radius = np.hypot(0.5 * (a - c), b)
    return np.stack([mean + radius, mean - radius], axis=-1)
