"""Agent detection in simulated scans (known-radius circle fits, segmentation, splitting)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pytest

from hdagap_msgs_py.types import LaserScanData, RobotState
from hdagap_tracking.detection import (
    DetectorParams,
    detect_agents,
    detect_agents_with_covariance,
)

if TYPE_CHECKING:
    from conftest import SimulatedLidar

PARAMS = DetectorParams()
ORIGIN = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
INCREMENT_RAD = 2 * math.pi / 360


def polar(distance_m: float, bearing_rad: float) -> np.ndarray:
    return distance_m * np.array([math.cos(bearing_rad), math.sin(bearing_rad)])


def nearest_errors(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Distance from each true centre to the nearest detection."""
    return np.min(np.linalg.norm(truth[:, None] - found[None], axis=2), axis=1)


@pytest.mark.parametrize("distance_m", [0.08, 0.12, 0.16, 0.2])
def test_known_radius_fit_on_noisy_arcs(lidar: SimulatedLidar, distance_m: float) -> None:
    rng = np.random.default_rng(int(distance_m * 1000))
    errors, nees = [], []
    for _ in range(300):
        centre = polar(distance_m, rng.uniform(-math.pi, math.pi))
        found, cov = detect_agents_with_covariance(lidar.scan(centre, rng=rng), ORIGIN, PARAMS)
        assert len(found) == 1
        e = found[0] - centre
        errors.append(np.linalg.norm(e))
        nees.append(e @ np.linalg.solve(cov[0], e))
    errors_m = np.array(errors)
    # Range noise is 0.01 m on a 0.05 m radius; fitting the centre with the radius known
    # brings it to a few millimetres.
    assert np.sqrt(np.mean(errors_m**2)) < 0.004
    assert np.max(errors_m) < 0.012
    # The reported covariance is honest: chi-square(2) has mean 2.
    assert 1.0 < np.mean(nees) < 3.0


def test_partial_arcs_at_the_range_limit(lidar: SimulatedLidar) -> None:
    # Nearest point 0.175 m: only a cap is inside the 0.2 m range, many returns censored.
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(300):
        centre = polar(0.225, rng.uniform(-math.pi, math.pi))
        found = detect_agents(lidar.scan(centre, rng=rng), ORIGIN, PARAMS)
        assert len(found) <= 1
        errors.extend(nearest_errors(found, centre[None]) if len(found) else [])
    assert len(errors) > 280
    assert np.sqrt(np.mean(np.square(errors))) < 0.007
    assert np.max(errors) < 0.02


def test_caps_too_shallow_to_locate_are_dropped(lidar: SimulatedLidar) -> None:
    rng = np.random.default_rng(2)
    counts = [
        len(detect_agents(lidar.scan(polar(0.245, b), rng=rng), ORIGIN, PARAMS))
        for b in rng.uniform(-math.pi, math.pi, 100)
    ]
    assert sum(counts) <= 5


def test_partially_occluded_agent_behind_another(lidar: SimulatedLidar) -> None:
    rng = np.random.default_rng(3)
    # The far agent spans bearings 32-62 degrees; the near one hides it below 39.
    truth = np.array([[0.08, 0.0], [0.13, 0.14]])
    for _ in range(50):
        found = detect_agents(lidar.scan(truth, rng=rng), ORIGIN, PARAMS)
        assert len(found) == 2
        # The far agent shows a 23-degree arc near the range limit: errors like a partial cap.
        assert np.all(nearest_errors(found, truth) < 0.02)


def test_two_separated_agents_in_the_odom_frame(lidar: SimulatedLidar) -> None:
    rng = np.random.default_rng(4)
    pose = RobotState(0.4, -0.3, 1.0, 0.01, 0.0)
    truth = pose.position + np.array([[0.1, 0.1], [-0.12, 0.05]])
    for _ in range(50):
        found = detect_agents(lidar.scan(truth, pose=pose, rng=rng), pose, PARAMS)
        assert len(found) == 2
        assert np.all(nearest_errors(found, truth) < 0.01)


@pytest.mark.parametrize("separation_m", [0.07, 0.09])
def test_two_overlapping_agents_are_split(lidar: SimulatedLidar, separation_m: float) -> None:
    # Agents pass through each other: side by side and overlapping, they form one segment.
    rng = np.random.default_rng(5)
    resolved = 0
    for _ in range(200):
        bearing = rng.uniform(-math.pi, math.pi)
        middle = polar(0.13, bearing)
        across = polar(separation_m / 2, bearing + math.pi / 2)
        truth = np.array([middle - across, middle + across])
        found = detect_agents(lidar.scan(truth, rng=rng), ORIGIN, PARAMS)
        assert len(found) <= 2
        if len(found) == 2:
            resolved += 1
            assert np.all(nearest_errors(found, truth) < 0.03)
    assert resolved >= 190


def test_unresolvable_overlap_is_one_detection_with_wide_covariance(
    lidar: SimulatedLidar,
) -> None:
    rng = np.random.default_rng(6)
    truth = np.array([[0.12, -0.015], [0.12, 0.015]])
    found, cov = detect_agents_with_covariance(lidar.scan(truth, rng=rng), ORIGIN, PARAMS)
    assert len(found) == 1
    _, alone_cov = detect_agents_with_covariance(lidar.scan(truth[:1], rng=rng), ORIGIN, PARAMS)
    # Across the bearing (y here) the blob's centre is uncertain by about half the separation.
    assert cov[0, 1, 1] > 4 * alone_cov[0, 1, 1]
    assert np.sqrt(cov[0, 1, 1]) > 0.005


def test_single_agents_are_rarely_split(lidar: SimulatedLidar) -> None:
    rng = np.random.default_rng(7)
    counts = [
        len(detect_agents(lidar.scan(polar(d, b), rng=rng), ORIGIN, PARAMS))
        for d, b in zip(
            rng.uniform(0.07, 0.22, 500), rng.uniform(-math.pi, math.pi, 500), strict=True
        )
    ]
    assert counts.count(1) >= 495
    assert max(counts) <= 2


def test_agent_across_the_wrap_at_pi(lidar: SimulatedLidar) -> None:
    rng = np.random.default_rng(8)
    # Bearing pi: the agent's beams are the first and the last of the scan.
    truth = np.array([[-0.12, 0.004]])
    for _ in range(50):
        scan = lidar.scan(truth, rng=rng)
        assert np.isfinite(scan.ranges_m[0]) and np.isfinite(scan.ranges_m[-1])
        found = detect_agents(scan, ORIGIN, PARAMS)
        assert len(found) == 1
        assert nearest_errors(found, truth)[0] < 0.01


def test_nothing_in_range(lidar: SimulatedLidar) -> None:
    scan = lidar.scan(np.array([[1.0, 1.0]]))
    assert np.all(np.isinf(scan.ranges_m))
    found, cov = detect_agents_with_covariance(scan, ORIGIN, PARAMS)
    assert found.shape == (0, 2)
    assert cov.shape == (0, 2, 2)


def test_nan_beams_are_ignored(lidar: SimulatedLidar) -> None:
    rng = np.random.default_rng(9)
    truth = np.array([[0.0, 0.12]])
    scan = lidar.scan(truth, rng=rng)
    ranges = scan.ranges_m.copy()
    hits = np.flatnonzero(np.isfinite(ranges))
    ranges[hits[::4]] = np.nan
    ranges[:20] = np.nan
    holed = LaserScanData(0.0, scan.angle_min_rad, INCREMENT_RAD, 0.0, 0.2, ranges)
    found = detect_agents(holed, ORIGIN, PARAMS)
    assert len(found) == 1
    assert nearest_errors(found, truth)[0] < 0.01
    all_nan = LaserScanData(0.0, -math.pi, INCREMENT_RAD, 0.0, 0.2, np.full(360, np.nan))
    assert detect_agents(all_nan, ORIGIN, PARAMS).shape == (0, 2)


def test_out_of_bounds_and_contact_readings_are_ignored() -> None:
    ranges = np.full(360, np.inf)
    ranges[100:140] = 0.5  # beyond range_max: not a return
    ranges[200:230] = 0.005  # below range_min
    scan = LaserScanData(0.0, -math.pi, INCREMENT_RAD, 0.01, 0.2, ranges)
    assert detect_agents(scan, ORIGIN, PARAMS).shape == (0, 2)
    # The simulator reports contact (sensor inside an agent) as zero on every beam.
    contact = LaserScanData(0.0, -math.pi, INCREMENT_RAD, 0.0, 0.2, np.zeros(360))
    assert detect_agents(contact, ORIGIN, PARAMS).shape == (0, 2)


def test_invalid_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="min_beams"):
        DetectorParams(min_beams=2)


def _partial(scan: LaserScanData, first: int, count: int) -> LaserScanData:
    """Beams ``first .. first + count - 1`` of a scan: a partial field of view."""
    return LaserScanData(
        scan.stamp_s,
        scan.angle_min_rad + first * scan.angle_increment_rad,
        scan.angle_increment_rad,
        scan.range_min_m,
        scan.range_max_m,
        scan.ranges_m[first : first + count].copy(),
    )


def test_partial_field_of_view_places_agents_by_their_beam_angles(
    lidar: SimulatedLidar,
) -> None:
    rng = np.random.default_rng(11)
    ahead, behind = polar(0.12, math.radians(40.0)), polar(0.12, math.pi)
    for _ in range(20):
        full = lidar.scan(np.array([ahead, behind]), rng=rng)
        front = _partial(full, 90, 181)  # -90 .. +90 degrees
        found = detect_agents(front, ORIGIN, PARAMS)
        assert len(found) == 1
        assert nearest_errors(found, ahead[None])[0] < 0.01
        # The same beams listed clockwise (negative increment) describe the same world.
        mirrored = LaserScanData(
            0.0, front.angle_max_rad, -front.angle_increment_rad, 0.0, 0.2, front.ranges_m[::-1]
        )
        np.testing.assert_allclose(detect_agents(mirrored, ORIGIN, PARAMS), found, atol=1e-9)


def test_partial_field_of_view_is_not_joined_across_its_uncovered_sector(
    lidar: SimulatedLidar,
) -> None:
    # Two agents, one seen by the first beams of the scan and one by the last: in a full scan
    # those beams are neighbours, in a 354-degree field of view six beams are missing between
    # them and nothing may chain or rejoin the two.
    a, b = polar(0.1, math.radians(-174.0)), polar(0.1, math.radians(174.5))
    full = lidar.scan(np.array([a, b]))
    scan = _partial(full, 3, 354)
    assert np.isfinite(scan.ranges_m[0]) and np.isfinite(scan.ranges_m[-1])
    found = detect_agents(scan, ORIGIN, PARAMS)
    assert len(found) == 2
    assert np.all(nearest_errors(found, np.array([a, b])) < 0.005)
