"""Track updates from the scan's beams: each confirmed track fitted to the returns it explains.

The detector (:mod:`hdagap_tracking.detection`) fits circles to runs of beams one scan at a time.
Where agents overlap, a run holds the blob of two, and its fit (or its split) is off by up to a
couple of centimetres: the track that takes it learns a wrong velocity. A tracker knows more than
one scan does: where each tracked agent should be. This module uses that knowledge at the level
of the beams.

1. **Attribution** (:func:`attribute_beams`). Every valid return is given to the predicted
   circle its beam meets first, provided the measured range agrees with the predicted one within
   ``gate_sigmas`` standard deviations (range noise and the track's own uncertainty along the
   beam) and the beam does not graze the circle (it passes within ``grazing_fraction`` radii of
   the centre, where the range depends smoothly on the centre). The first circle is found
   among circles widened by ``rim_m``, so that a return from the rim of a nearer agent, whose
   predicted edge may be off by a few millimetres, goes to no track rather than to the agent
   behind it. A return in front of the first predicted circle (an untracked agent) or far
   behind it goes to no track, and so does one whose predicted range lies within
   ``censor_sigmas`` noise deviations of the maximum range (there only the returns that read
   short survive censoring, the bias the detector drops such caps for).
2. **Update** (:func:`update_from_beams`). Each track with at least ``min_beams`` returns is
   corrected by an iterated extended Kalman filter on those ranges: the measurement of beam
   ``b`` is its range ``rho_b = h_b(p) + v``, ``h_b`` the distance from the sensor along the
   beam to the circle of radius ``r`` centred at the track's position ``p``, ``v ~ N(0,
   sigma^2)``. Linearised at the iterate ``p_i`` with ``G = dh/dp``, the beams give the
   position information ``L = G^T G / sigma^2``; a floor ``floor_m`` (a bias shared by all the
   beams of one agent, which their number does not average away) caps it at ``L (I + f^2
   L)^-1``. The prediction is the prior, so an agent of which the scan shows a few beams only
   (partly hidden behind another) moves as little as those beams deserve, where a fit of those
   beams alone could put it anywhere along the arc.
3. **Validation** (:func:`shift_mahalanobis2`). The update moves the centre by ``d``; if the
   returns are the track's agent, ``d ~ N(0, P_prior - P_post)`` (the part of the prior the
   returns resolve). A shift outside the tracker's chi-square gate says the returns are not
   (only) that agent: typically an untracked agent that walked out in front of the tracked one
   from the blob they formed, whose returns lie a centimetre or two short of the predicted
   circle and would drag the track onto it. The tracker then discards the update.

Only the scan and the predicted tracks go in: no ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from hdagap_msgs_py.types import FloatArray, LaserScanData, RobotState
from hdagap_tracking.detection import valid_returns

_MIN_SINE = 0.3
"""Smallest ``sqrt(1 - (offset / r)^2)`` used in a Jacobian: an iterate that moved a beam to
the circle's rim keeps a finite derivative."""


@dataclass(frozen=True)
class BeamScan:
    """The valid returns of one scan, in ``odom``.

    Attributes:
        origin_xy_m: sensor position, shape (2,).
        bearings_rad: beam bearings in ``odom``, shape (n,).
        ranges_m: measured ranges, shape (n,).
        sigma_m: range noise standard deviation.
        range_max_m: the scan's maximum range (a noisy return beyond it reads ``inf``).
    """

    origin_xy_m: FloatArray
    bearings_rad: FloatArray
    ranges_m: FloatArray
    sigma_m: float
    range_max_m: float

    @classmethod
    def from_scan(cls, scan: LaserScanData, pose: RobotState, sigma_m: float) -> BeamScan:
        """The scan's valid returns (finite, within ``[range_min, range_max]``, positive)."""
        ranges = np.asarray(scan.ranges_m, dtype=float)
        valid = valid_returns(scan)
        return cls(
            origin_xy_m=np.array(pose.position, dtype=float),
            bearings_rad=pose.yaw_rad + scan.angles_rad[valid],
            ranges_m=ranges[valid],
            sigma_m=sigma_m,
            range_max_m=scan.range_max_m,
        )

    @cached_property
    def directions(self) -> FloatArray:
        """Unit beam directions, shape (n, 2) (computed once: attribution and update use it)."""
        return np.column_stack([np.cos(self.bearings_rad), np.sin(self.bearings_rad)])


def _hit(
    u: FloatArray, w: FloatArray, radius_m: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Range along beams ``u`` to circles centred at ``w`` (relative to the sensor).

    Broadcasts over leading axes; ``u`` and ``w`` end in 2. Returns ``(t, along, offset2,
    sine)``: the range to the near side (valid where ``offset2 < r^2`` and ``along > 0``), the
    centre's distance along the beam, its squared distance from the beam, and ``sqrt(1 -
    offset2 / r^2)``.
    """
    along = np.sum(u * w, axis=-1)
    offset2 = np.sum(w * w, axis=-1) - along**2
    sine = np.sqrt(np.clip(1.0 - offset2 / radius_m**2, 0.0, None))
    return along - radius_m * sine, along, offset2, sine


def _range_and_jacobian(
    u: FloatArray, w: FloatArray, radius_m: float
) -> tuple[FloatArray, FloatArray]:
    """Range along beams ``u`` (n, 2) to circles at ``w`` (n, 2) and its derivative with respect
    to the centre, ``u + (w - (u.w) u) / sqrt(r^2 - offset^2)`` (bounded near the rim)."""
    t, along, _, sine = _hit(u, w, radius_m)
    g = u + (w - along[:, None] * u) / (radius_m * np.maximum(sine, _MIN_SINE)[:, None])
    return t, g


def attribute_beams(
    beams: BeamScan,
    centres_xy_m: FloatArray,
    cov_pos_m2: FloatArray,
    radius_m: float,
    gate_sigmas: float,
    grazing_fraction: float,
    censor_sigmas: float,
    rim_m: float,
) -> np.ndarray:
    """The track each return belongs to, ``-1`` for none (see the module notes).

    Args:
        beams: the scan's returns.
        centres_xy_m: predicted track centres, shape (m, 2).
        cov_pos_m2: their position covariances, shape (m, 2, 2).
        radius_m: agent radius.
        gate_sigmas: a return belongs to its first circle when its range is within this many
            standard deviations of the predicted one.
        grazing_fraction: and when the beam passes within this fraction of a radius of the
            centre.
        censor_sigmas: and when the predicted range is this many noise deviations inside the
            maximum range: nearer the limit the returns that survive censoring read short.
        rim_m: circles are widened by this much to find the first one a beam meets (so a
            beam through the rim of a nearer agent goes to no one).

    Returns:
        (n,) track row per return.
    """
    n = len(beams.ranges_m)
    owner = np.full(n, -1, dtype=int)
    if n == 0 or len(centres_xy_m) == 0:
        return owner
    u = beams.directions
    w = np.asarray(centres_xy_m, dtype=float) - beams.origin_xy_m
    # The first circle is found among circles widened by ``rim_m``: a return from the rim of a
    # nearer agent, whose predicted edge may be off by a few mm, must not go to one behind it.
    wide, along, offset2, _ = _hit(u[:, None, :], w[None, :, :], radius_m + rim_m)
    wide = np.where((offset2 < (radius_m + rim_m) ** 2) & (along > 0.0), wide, np.inf)
    first = np.argmin(wide, axis=1)
    rows = np.arange(n)
    hit = np.isfinite(wide[rows, first]) & (
        offset2[rows, first] < (grazing_fraction * radius_m) ** 2
    )
    if not hit.any():
        return owner
    # The predicted range, its derivative with respect to the centre, and its variance.
    t_first, g = _range_and_jacobian(u[hit], w[first[hit]], radius_m)
    var = beams.sigma_m**2 + np.einsum("bi,bij,bj->b", g, cov_pos_m2[first[hit]], g)
    ok = (np.abs(beams.ranges_m[hit] - t_first) <= gate_sigmas * np.sqrt(var)) & (
        t_first <= beams.range_max_m - censor_sigmas * beams.sigma_m
    )
    owner[np.flatnonzero(hit)[ok]] = first[hit][ok]
    return owner


def update_from_beams(
    x: FloatArray,
    p: FloatArray,
    beams: BeamScan,
    owner: np.ndarray,
    radius_m: float,
    floor_m: float,
    iterations: int,
) -> tuple[FloatArray, FloatArray]:
    """Iterated EKF update of tracks from the returns attributed to them.

    Args:
        x: (m, 4) predicted states ``[x, y, vx, vy]``.
        p: (m, 4, 4) predicted covariances.
        beams: the scan's returns.
        owner: (n,) track row of each return (from :func:`attribute_beams`); each row of ``x``
            should own at least one.
        radius_m: agent radius.
        floor_m: standard deviation of a bias shared by one agent's returns (caps the
            information of many beams).
        iterations: linearisation points (1 is the extended Kalman filter).

    Returns:
        The corrected ``(x, P)`` of every row (rows without returns unchanged).
    """
    x_out, p_out = x.copy(), p.copy()
    mine = owner >= 0
    rows, beam_row = np.unique(owner[mine], return_inverse=True)
    if len(rows) == 0:
        return x_out, p_out
    u, rho = beams.directions[mine], beams.ranges_m[mine]
    prior_x, prior_p = x[rows], p[rows]
    n_rows = len(rows)
    eye = np.eye(2)
    pos = prior_x[:, :2].copy()
    for _ in range(iterations):
        w = pos[beam_row] - beams.origin_xy_m
        t, g = _range_and_jacobian(u, w, radius_m)
        # Linearised about pos: rho - h(pos) + G (pos - prior) ~ G (p - prior).
        r_lin = rho - t + np.sum(g * (pos - prior_x[:, :2])[beam_row], axis=1)
        info = np.zeros((n_rows, 2, 2))
        info_vec = np.zeros((n_rows, 2))
        np.add.at(info, beam_row, g[:, :, None] * g[:, None, :] / beams.sigma_m**2)
        np.add.at(info_vec, beam_row, g * (r_lin / beams.sigma_m**2)[:, None])
        cap = np.linalg.inv(eye + floor_m**2 * info)
        info = cap @ info
        info_vec = np.einsum("rij,rj->ri", cap, info_vec)
        # (P^-1 + E L E^T)^-1 by Woodbury, without inverting L (a few beams may not fix the
        # centre along every axis).
        gain = prior_p[:, :, :2] @ np.linalg.inv(eye + info @ prior_p[:, :2, :2])
        post_p = prior_p - gain @ info @ prior_p[:, :2, :]
        post_x = prior_x + np.einsum("rij,rj->ri", post_p[:, :, :2], info_vec)
        pos = post_x[:, :2]
    x_out[rows] = post_x
    p_out[rows] = 0.5 * (post_p + np.swapaxes(post_p, 1, 2))
    return x_out, p_out


def shift_mahalanobis2(
    prior_x: FloatArray, prior_p: FloatArray, post_x: FloatArray, post_p: FloatArray
) -> FloatArray:
    """Squared Mahalanobis length of an update's position shift, one per row.

    Under the model the shift ``d = post - prior`` of the centre is ``N(0, C)`` with ``C =
    P_prior - P_post`` (position blocks), so ``d^T C^+ d`` is chi-square with as many degrees
    of freedom as the returns fix (2, or 1 for a few returns along one line; the
    pseudo-inverse ``C^+`` ignores the axis they leave free, along which ``d`` is zero).

    Args:
        prior_x, post_x: (m, 4) states before and after.
        prior_p, post_p: (m, 4, 4) covariances before and after.

    Returns:
        (m,) squared lengths.
    """
    d = post_x[:, :2] - prior_x[:, :2]
    c = prior_p[:, :2, :2] - post_p[:, :2, :2]
    c = 0.5 * (c + np.swapaxes(c, 1, 2))
    # rcond well above round-off: C's eigenvalues are differences of covariances of ~1e-6 m^2.
    c_plus = np.linalg.pinv(c, rcond=1e-9, hermitian=True)
    return np.einsum("ri,rij,rj->r", d, c_plus, d)
