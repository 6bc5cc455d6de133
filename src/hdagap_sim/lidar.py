"""Planar lidar simulation: rays from the robot against circular agents.

A ray ``p(t) = o + t * d`` (``|d| = 1``, ``t >= 0``) meets the circle ``|p - c| = r`` where
``t^2 - 2 b t + q = 0`` with ``b = d . (c - o)`` and ``q = |c - o|^2 - r^2``. With ``q > 0``
(origin outside) both roots share the sign of ``b``, so the ray hits iff ``b > 0`` and the
discriminant ``b^2 - q >= 0``, first at ``t = b - sqrt(b^2 - q) = q / (b + sqrt(b^2 - q))``.
``q <= 0`` means the origin is inside (or on) the circle: every beam then reads 0.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from hdagap_msgs_py.types import FloatArray, LaserScanData

_FULL_CIRCLE_TOL_RAD = 1e-9


def ray_circle_distances(
    origin_xy_m: npt.ArrayLike,
    ray_angles_rad: npt.ArrayLike,
    centers_xy_m: npt.ArrayLike,
    radii_m: npt.ArrayLike,
) -> FloatArray:
    """Distance along each ray to the nearest circle, exact and noise-free.

    Args:
        origin_xy_m: ray origin (2,), in the frame of the circles.
        ray_angles_rad: ray directions (m,), in the frame of the circles.
        centers_xy_m: circle centres (n, 2).
        radii_m: circle radii (n,) or one radius for all.

    Returns:
        (m,) distances: ``inf`` for a ray that hits nothing, 0 for every ray if the origin lies in
        or on a circle. A tangent ray counts as a hit.
    """
    t = _distances_per_circle(origin_xy_m, ray_angles_rad, centers_xy_m, radii_m)
    return t.min(axis=0) if len(t) else np.full(t.shape[1], np.inf)


def first_circle_hit(
    origin_xy_m: npt.ArrayLike,
    ray_angles_rad: npt.ArrayLike,
    centers_xy_m: npt.ArrayLike,
    radii_m: npt.ArrayLike,
    range_max_m: float = math.inf,
) -> npt.NDArray[np.intp]:
    """Which circle each ray meets first within ``range_max_m``, noise-free (as
    :func:`ray_circle_distances` measures it).

    Returns:
        (m,) circle indices, ``-1`` for a ray that meets none within the range. With the origin
        in or on a circle, every ray meets (the first such) one at distance 0.
    """
    t = _distances_per_circle(origin_xy_m, ray_angles_rad, centers_xy_m, radii_m)
    if len(t) == 0:
        return np.full(t.shape[1], -1, dtype=np.intp)
    first = t.argmin(axis=0)
    distance = t[first, np.arange(t.shape[1])]
    return np.where(np.isfinite(distance) & (distance <= range_max_m), first, -1)


def _distances_per_circle(
    origin_xy_m: npt.ArrayLike,
    ray_angles_rad: npt.ArrayLike,
    centers_xy_m: npt.ArrayLike,
    radii_m: npt.ArrayLike,
) -> FloatArray:
    """(n, m) distance along each ray to each circle (``inf``: missed); with the origin in or on
    a circle, 0 for that circle on every ray and ``inf`` for the others."""
    angles = np.asarray(ray_angles_rad, dtype=float).reshape(-1)
    origin = np.asarray(origin_xy_m, dtype=float)
    rel = np.asarray(centers_xy_m, dtype=float).reshape(-1, 2) - origin
    radii = np.broadcast_to(np.asarray(radii_m, dtype=float), (len(rel),))
    if len(rel) == 0:
        return np.full((0, len(angles)), np.inf)
    q = np.einsum("ij,ij->i", rel, rel) - radii * radii
    inside = np.flatnonzero(q <= 0.0)
    if len(inside):
        t = np.full((len(rel), len(angles)), np.inf)
        t[inside[0]] = 0.0
        return t
    # Circles x beams in one product: b[j, i] = (c_j - o) . d_i.
    b = rel @ np.stack([np.cos(angles), np.sin(angles)])
    q_col = q[:, None]
    # The remaining work reuses one buffer in place: beams x circles temporaries exceed malloc's
    # mmap threshold, and fresh page-faulted buffers would cost several times the arithmetic.
    t = b * b
    t -= q_col
    hit = (t >= 0.0) & (b > 0.0)
    np.sqrt(t, out=t, where=hit)
    t += b
    # q / (b + sqrt(disc)) equals b - sqrt(disc) but does not cancel when q << b^2 (origin close
    # to the circle).
    np.divide(q_col, t, out=t, where=hit)
    np.copyto(t, np.inf, where=~hit)
    return t


def beam_layout(n_beams: int, fov_rad: float) -> tuple[float, float]:
    """First beam angle and beam spacing in ``base_scan``.

    A full circle has ``n_beams`` evenly spaced beams from ``-pi`` (none repeated at ``+pi``); a
    partial field of view is centred on the heading with its end beams at ``+-fov_rad / 2``.

    Returns:
        ``(angle_min_rad, angle_increment_rad)``.
    """
    if fov_rad >= 2 * math.pi - _FULL_CIRCLE_TOL_RAD:
        return -math.pi, 2 * math.pi / n_beams
    if n_beams < 2:
        raise ValueError(f"a partial field of view needs at least 2 beams, got {n_beams}")
    return -0.5 * fov_rad, fov_rad / (n_beams - 1)


def cast_scan(
    origin_xy_m: npt.ArrayLike,
    yaw_rad: float,
    centers_xy_m: npt.ArrayLike,
    radii_m: npt.ArrayLike | float,
    *,
    n_beams: int,
    range_max_m: float,
    fov_rad: float = 2 * math.pi,
    noise_sigma_m: float,
    rng: np.random.Generator,
    stamp_s: float = 0.0,
    range_min_m: float = 0.0,
) -> LaserScanData:
    """Simulate one lidar scan of circular agents.

    Only true hits at range ``<= range_max_m`` return; they get additive ``N(0, noise_sigma_m^2)``
    noise, after which a value above ``range_max_m`` becomes ``inf`` (no return) and one below
    ``range_min_m`` is clipped to it. With the origin inside an agent every beam reads 0.

    Args:
        origin_xy_m: sensor position (2,) in ``odom``.
        yaw_rad: sensor heading in ``odom``; beam angles are relative to it.
        centers_xy_m: agent centres (n, 2) in ``odom``.
        radii_m: agent radii (n,) or one radius for all.
        n_beams: number of beams.
        range_max_m: maximum range.
        fov_rad: angular field of view; ``2 * pi`` is a full circle.
        noise_sigma_m: standard deviation of the range noise.
        rng: source of the range noise; exactly ``n_beams`` normals are drawn per scan, so the
            stream's position depends only on how many scans were taken.
        stamp_s: scan time.
        range_min_m: minimum range.

    Returns:
        The scan in ``base_scan``.
    """
    if n_beams < 1 or range_max_m <= 0.0 or noise_sigma_m < 0.0 or range_min_m < 0.0:
        raise ValueError(
            f"invalid lidar parameters: n_beams={n_beams}, range_max_m={range_max_m}, "
            f"noise_sigma_m={noise_sigma_m}, range_min_m={range_min_m}"
        )
    angle_min_rad, angle_increment_rad = beam_layout(n_beams, fov_rad)
    origin = np.asarray(origin_xy_m, dtype=float)
    centers = np.asarray(centers_xy_m, dtype=float).reshape(-1, 2)
    radii = np.broadcast_to(np.asarray(radii_m, dtype=float), (len(centers),))
    # Circles whose near edge is out of range cannot produce a return; dropping them keeps the
    # beams x circles product small (a few agents instead of the whole crowd).
    near = np.hypot(centers[:, 0] - origin[0], centers[:, 1] - origin[1]) - radii <= range_max_m
    beam_angles = angle_min_rad + angle_increment_rad * np.arange(n_beams)
    true_ranges = ray_circle_distances(origin, beam_angles + yaw_rad, centers[near], radii[near])
    noise = rng.normal(0.0, noise_sigma_m, n_beams)
    hit = true_ranges <= range_max_m
    noisy = np.maximum(true_ranges + noise, range_min_m)
    ranges = np.where(hit & (noisy <= range_max_m), noisy, np.inf)
    # Contact is reported as exactly 0 (not a noisy or clipped value) so it stays unmistakable.
    ranges[true_ranges == 0.0] = 0.0
    return LaserScanData(
        stamp_s=float(stamp_s),
        angle_min_rad=angle_min_rad,
        angle_increment_rad=angle_increment_rad,
        range_min_m=float(range_min_m),
        range_max_m=float(range_max_m),
        ranges_m=ranges,
    )
