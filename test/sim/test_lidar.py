"""Lidar ray casting: exact ray-circle geometry, beam layout, range limits and noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdagap_sim.lidar import beam_layout, cast_scan, first_circle_hit, ray_circle_distances


def _rays(*angles_rad: float) -> np.ndarray:
    return np.array(angles_rad, dtype=float)


def test_hit_in_front_at_near_edge() -> None:
    d = ray_circle_distances((0.0, 0.0), _rays(0.0), [[1.0, 0.0]], 0.25)
    assert d[0] == pytest.approx(0.75)


def test_off_axis_hit_matches_chord_geometry() -> None:
    # Circle (2, 0.3) r 0.5 on the x axis: near root of t^2 - 4t + (4.09 - 0.25) = 0.
    d = ray_circle_distances((0.0, 0.0), _rays(0.0), [[2.0, 0.3]], 0.5)
    assert d[0] == pytest.approx(2.0 - math.sqrt(0.25 - 0.09))


def test_miss_is_inf() -> None:
    d = ray_circle_distances((0.0, 0.0), _rays(0.0, math.pi / 2), [[1.0, 0.6]], 0.5)
    assert np.isinf(d[0])
    assert np.isinf(d[1])


def test_tangent_ray_hits_at_touch_point() -> None:
    d = ray_circle_distances((0.0, 0.0), _rays(0.0), [[1.0, 0.5]], 0.5)
    assert d[0] == pytest.approx(1.0)


def test_circle_behind_is_not_hit() -> None:
    d = ray_circle_distances((0.0, 0.0), _rays(0.0, math.pi), [[-2.0, 0.0]], 0.5)
    assert np.isinf(d[0])
    assert d[1] == pytest.approx(1.5)


def test_origin_inside_gives_zero_on_every_ray() -> None:
    d = ray_circle_distances(
        (0.0, 0.0), _rays(0.0, 1.0, 2.0), [[0.02, 0.0], [3.0, 0.0]], [0.05, 0.5]
    )
    np.testing.assert_array_equal(d, 0.0)


def test_nearest_of_two_circles_regardless_of_order() -> None:
    circles = np.array([[3.0, 0.0], [1.0, 0.0]])
    d = ray_circle_distances((0.0, 0.0), _rays(0.0), circles, [0.5, 0.5])
    d_rev = ray_circle_distances((0.0, 0.0), _rays(0.0), circles[::-1], [0.5, 0.5])
    assert d[0] == pytest.approx(0.5)
    assert d_rev[0] == pytest.approx(0.5)


def test_origin_offset_is_respected() -> None:
    d = ray_circle_distances((1.0, 2.0), _rays(math.pi / 2), [[1.0, 3.0]], 0.25)
    assert d[0] == pytest.approx(0.75)


def test_no_circles_gives_inf() -> None:
    d = ray_circle_distances((0.0, 0.0), _rays(0.0, 1.0), np.empty((0, 2)), np.empty(0))
    assert np.isinf(d).all()


def test_full_circle_layout_has_no_duplicate_beam() -> None:
    angle_min, inc = beam_layout(360, 2 * math.pi)
    assert angle_min == pytest.approx(-math.pi)
    assert inc == pytest.approx(2 * math.pi / 360)
    scan = cast_scan(
        (0.0, 0.0),
        0.0,
        np.empty((0, 2)),
        0.05,
        n_beams=360,
        range_max_m=0.2,
        noise_sigma_m=0.0,
        rng=np.random.default_rng(0),
    )
    assert len(scan.ranges_m) == 360
    assert scan.angle_max_rad == pytest.approx(math.pi - 2 * math.pi / 360)


def test_partial_fov_layout_is_centred_with_end_beams_at_edges() -> None:
    scan = cast_scan(
        (0.0, 0.0),
        0.0,
        np.empty((0, 2)),
        0.05,
        n_beams=5,
        range_max_m=0.2,
        fov_rad=math.pi / 2,
        noise_sigma_m=0.0,
        rng=np.random.default_rng(0),
    )
    np.testing.assert_allclose(
        scan.angles_rad, [-math.pi / 4, -math.pi / 8, 0.0, math.pi / 8, math.pi / 4]
    )


def test_partial_fov_sees_only_inside_fov() -> None:
    # Circles straight ahead and straight behind; a 90 degree fov sees only the one ahead.
    scan = cast_scan(
        (0.0, 0.0),
        0.0,
        [[1.0, 0.0], [-1.0, 0.0]],
        0.25,
        n_beams=5,
        range_max_m=2.0,
        fov_rad=math.pi / 2,
        noise_sigma_m=0.0,
        rng=np.random.default_rng(0),
    )
    assert scan.ranges_m[2] == pytest.approx(0.75)
    assert np.isinf(scan.ranges_m[[0, 1, 3, 4]]).all()


def test_yaw_rotates_beams_into_robot_frame() -> None:
    # Robot faces +y; the circle at +y is seen by the beam at robot angle 0 (index 2 of
    # -pi, -pi/2, 0, pi/2), not by the one pointing along world +x (robot angle -pi/2).
    scan = cast_scan(
        (0.0, 0.0),
        math.pi / 2,
        [[0.0, 1.0]],
        0.5,
        n_beams=4,
        range_max_m=2.0,
        noise_sigma_m=0.0,
        rng=np.random.default_rng(0),
    )
    assert scan.ranges_m[2] == pytest.approx(0.5)
    assert np.isinf(scan.ranges_m[[0, 1, 3]]).all()


def test_range_max_cutoff_is_inclusive() -> None:
    # Binary-exact numbers: near edges at 0.375 (beyond) and exactly at range_max 0.25.
    circles = [[0.5, 0.0], [0.0, 0.375]]
    scan = cast_scan(
        (0.0, 0.0),
        0.0,
        circles,
        0.125,
        n_beams=4,
        range_max_m=0.25,
        noise_sigma_m=0.0,
        rng=np.random.default_rng(0),
    )
    assert np.isinf(scan.ranges_m[2])  # beam along +x
    assert scan.ranges_m[3] == 0.25  # beam along +y
    wide = cast_scan(
        (0.0, 0.0),
        0.0,
        circles,
        0.125,
        n_beams=4,
        range_max_m=0.5,
        noise_sigma_m=0.0,
        rng=np.random.default_rng(0),
    )
    assert wide.ranges_m[2] == pytest.approx(0.375)


def test_origin_inside_agent_reads_zero_despite_noise_and_range_min() -> None:
    scan = cast_scan(
        (0.0, 0.0),
        0.0,
        [[0.01, 0.0]],
        0.05,
        n_beams=36,
        range_max_m=0.2,
        noise_sigma_m=0.01,
        rng=np.random.default_rng(0),
        range_min_m=0.02,
    )
    np.testing.assert_array_equal(scan.ranges_m, 0.0)


def test_nothing_hit_gives_inf() -> None:
    scan = cast_scan(
        (0.0, 0.0),
        0.3,
        [[5.0, 5.0]],
        0.05,
        n_beams=360,
        range_max_m=0.2,
        noise_sigma_m=0.01,
        rng=np.random.default_rng(0),
    )
    assert np.isinf(scan.ranges_m).all()


def _scan_of_big_circle_ahead(sigma_m: float, seed: int, n_beams: int = 20000) -> np.ndarray:
    # A 0.5 rad fov at a circle of radius 1 at distance 2 (half-angle 0.52 rad): every beam hits.
    return cast_scan(
        (0.0, 0.0),
        0.0,
        [[2.0, 0.0]],
        1.0,
        n_beams=n_beams,
        range_max_m=10.0,
        fov_rad=0.5,
        noise_sigma_m=sigma_m,
        rng=np.random.default_rng(seed),
    ).ranges_m


def test_noise_is_zero_mean_gaussian_with_sigma() -> None:
    true = _scan_of_big_circle_ahead(0.0, seed=1)
    noisy = _scan_of_big_circle_ahead(0.01, seed=1)
    assert np.isfinite(true).all()
    err = noisy - true
    assert np.std(err) == pytest.approx(0.01, rel=0.03)
    assert abs(np.mean(err)) < 4 * 0.01 / math.sqrt(len(err))


def test_noise_is_reproducible_for_a_seed() -> None:
    np.testing.assert_array_equal(
        _scan_of_big_circle_ahead(0.01, seed=7), _scan_of_big_circle_ahead(0.01, seed=7)
    )
    assert not np.array_equal(
        _scan_of_big_circle_ahead(0.01, seed=7), _scan_of_big_circle_ahead(0.01, seed=8)
    )


def test_noisy_value_beyond_range_max_becomes_inf() -> None:
    # True range 0.199 with sigma 0.01: about half the noisy values exceed range_max 0.2.
    scan = cast_scan(
        (0.0, 0.0),
        0.0,
        [[0.249, 0.0]],
        0.05,
        n_beams=1000,
        range_max_m=0.2,
        fov_rad=1e-6,
        noise_sigma_m=0.01,
        rng=np.random.default_rng(3),
    )
    finite = np.isfinite(scan.ranges_m)
    assert 0.35 < finite.mean() < 0.65
    assert (scan.ranges_m[finite] <= 0.2).all()


def test_noisy_value_below_range_min_is_clipped() -> None:
    # True range 0.05 at range_min 0.05: about half the noisy values are clipped to it.
    scan = cast_scan(
        (0.0, 0.0),
        0.0,
        [[0.1, 0.0]],
        0.05,
        n_beams=1000,
        range_max_m=0.2,
        fov_rad=1e-6,
        noise_sigma_m=0.01,
        rng=np.random.default_rng(4),
        range_min_m=0.05,
    )
    assert (scan.ranges_m >= 0.05).all()
    assert 0.35 < np.mean(scan.ranges_m == 0.05) < 0.65


def test_scan_metadata() -> None:
    scan = cast_scan(
        (0.0, 0.0),
        0.0,
        np.empty((0, 2)),
        0.05,
        n_beams=8,
        range_max_m=0.2,
        noise_sigma_m=0.0,
        rng=np.random.default_rng(0),
        stamp_s=1.5,
        range_min_m=0.01,
    )
    assert scan.stamp_s == 1.5
    assert scan.range_min_m == 0.01
    assert scan.range_max_m == 0.2
    assert scan.frame_id == "base_scan"


def _reference_distance(angle_rad: float, centers: np.ndarray, radii: np.ndarray) -> float:
    """Scalar ray-circle intersection from the origin, straight from the quadratic formula."""
    dx, dy = math.cos(angle_rad), math.sin(angle_rad)
    best = math.inf
    for (cx, cy), r in zip(centers, radii, strict=True):
        b = dx * cx + dy * cy
        disc = b * b - (cx * cx + cy * cy - r * r)
        if disc >= 0.0 and b - math.sqrt(disc) > 0.0:
            best = min(best, b - math.sqrt(disc))
    return best


def test_dense_crowd_matches_scalar_reference() -> None:
    rng = np.random.default_rng(5)
    centers = rng.uniform(-1.0, 1.0, size=(50, 2))
    centers = centers[np.hypot(*centers.T) > 0.1]
    radii = rng.uniform(0.02, 0.08, size=len(centers))
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    got = ray_circle_distances((0.0, 0.0), angles, centers, radii)
    expected = [_reference_distance(a, centers, radii) for a in angles]
    np.testing.assert_allclose(got, expected, rtol=1e-9)
    assert np.isfinite(got).sum() > 100


def test_first_circle_hit_names_the_nearer_circle_and_respects_the_range() -> None:
    circles = np.array([[3.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    first = first_circle_hit((0.0, 0.0), _rays(0.0, math.pi / 2, math.pi), circles, 0.5)
    assert first.tolist() == [1, 2, -1]
    # The circle straight up is 1.5 m away: beyond a 1 m range; the nearer one at 0.5 m is not.
    near_only = first_circle_hit((0.0, 0.0), _rays(0.0, math.pi / 2), circles, 0.5, 1.0)
    assert near_only.tolist() == [1, -1]
    assert first_circle_hit((0.0, 0.0), _rays(0.0), np.empty((0, 2)), 0.5).tolist() == [-1]
    # From inside the second circle every ray meets it, at distance 0.
    inside = first_circle_hit((1.1, 0.0), _rays(0.0, 2.0, 4.0), circles, 0.5, 0.1)
    assert inside.tolist() == [1, 1, 1]
