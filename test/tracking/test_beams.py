"""Track updates from the scan's returns: attribution to the first circle, the iterated EKF."""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.stats import chi2

from hdagap_msgs_py.types import LaserScanData, RobotState
from hdagap_tracking.beams import (
    BeamScan,
    attribute_beams,
    shift_mahalanobis2,
    update_from_beams,
)
from hdagap_tracking.detection import DetectorParams, detect_agents_with_covariance
from hdagap_tracking.tracker import MultiTargetTracker, TrackerParams

if TYPE_CHECKING:
    from conftest import SimulatedLidar

RADIUS_M = 0.05
SIGMA_M = 0.01
AT_ORIGIN = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)


def beams_of(lidar: SimulatedLidar, centres: list[list[float]], **kwargs: object) -> BeamScan:
    scan = lidar.scan(centres, **kwargs)  # type: ignore[arg-type]
    return BeamScan.from_scan(scan, AT_ORIGIN, SIGMA_M)


def attribute(
    beams: BeamScan, centres: list[list[float]], sd_m: float = 0.002, grazing: float = 0.95
) -> np.ndarray:
    cov = np.broadcast_to(sd_m**2 * np.eye(2), (len(centres), 2, 2))
    return attribute_beams(beams, np.array(centres), cov, RADIUS_M, 3.0, grazing, 2.0, 0.005)


def test_a_return_goes_to_the_circle_its_beam_meets_first(lidar: SimulatedLidar) -> None:
    # B is half hidden behind A: the beams on A's arc are A's, the rest of B's arc is B's.
    # A spans bearings -30..30 degrees, B 15..50 degrees behind it.
    a, b = [0.1, 0.0], [0.14, 0.09]
    beams = beams_of(lidar, [a, b])
    owner = attribute(beams, [a, b])
    bearing = np.rad2deg(beams.bearings_rad)
    assert np.all(owner[np.abs(bearing) < 28.0] == 0)
    assert np.all(owner[(bearing > 34.0) & (bearing < 48.0)] == 1)
    # Beams just past A's rim (5 mm, 3 degrees at 0.1 m) may be A's: they go to no one, as do
    # the grazing beams at the rims.
    assert np.all(owner[(bearing > 30.0) & (bearing < 33.0)] == -1)
    assert np.all((bearing[owner == 1] > 33.0) & (bearing[owner == 1] < 50.0))
    assert np.count_nonzero(owner == -1) <= 9


def test_a_return_in_front_of_the_predicted_circle_is_not_attributed(
    lidar: SimulatedLidar,
) -> None:
    # An untracked agent stands in front of the tracked one: its returns are 4 cm short.
    tracked, untracked = [0.15, 0.0], [0.09, -0.03]
    beams = beams_of(lidar, [tracked, untracked])
    owner = attribute(beams, [tracked])
    wrapped = np.angle(np.exp(1j * beams.bearings_rad))
    hidden = (wrapped > np.deg2rad(-12)) & (wrapped < np.deg2rad(2))
    assert hidden.any()
    assert np.all(owner[hidden & (beams.ranges_m < 0.09)] == -1)
    assert np.count_nonzero(owner == 0) >= 3


def test_returns_near_the_range_limit_are_not_attributed(lidar: SimulatedLidar) -> None:
    # The near side of this agent is 1 cm inside the 0.2 m limit, less than 2 noise deviations:
    # of its returns only those that read short survive censoring.
    centre = [0.24, 0.0]
    beams = beams_of(lidar, [centre])
    assert len(beams.ranges_m) > 0
    assert np.all(attribute(beams, [centre]) == -1)
    near = [0.2, 0.0]
    assert np.count_nonzero(attribute(beams_of(lidar, [near]), [near]) == 0) >= 10


def map_estimate(beams: BeamScan, prior: np.ndarray, prior_cov: np.ndarray) -> np.ndarray:
    """The maximum a posteriori centre, by a general least-squares solver (no floor)."""
    u = beams.directions
    prior_sqrt_info = np.linalg.cholesky(np.linalg.inv(prior_cov)).T

    def residuals(p: np.ndarray) -> np.ndarray:
        w = p - beams.origin_xy_m
        along = u @ w
        offset2 = w @ w - along**2
        h = along - np.sqrt(np.clip(RADIUS_M**2 - offset2, 0.0, None))
        return np.concatenate([(beams.ranges_m - h) / SIGMA_M, prior_sqrt_info @ (p - prior)])

    return np.asarray(least_squares(residuals, prior, xtol=1e-12, ftol=1e-12).x)


def subset(beams: BeamScan, keep: np.ndarray) -> BeamScan:
    return BeamScan(beams.origin_xy_m, beams.bearings_rad[keep], beams.ranges_m[keep], SIGMA_M, 0.2)


@pytest.mark.parametrize("hidden", [False, True])
def test_update_is_the_maximum_a_posteriori_centre(lidar: SimulatedLidar, hidden: bool) -> None:
    rng = np.random.default_rng(3)
    truth = [0.14, 0.05]
    # Hidden: an untracked agent in front leaves only a few of this one's returns.
    beams = beams_of(lidar, [truth, [0.08, -0.02]] if hidden else [truth], rng=rng)
    x = np.array([[truth[0] + 0.004, truth[1] - 0.003, 0.01, 0.0]])
    p = np.diag([3e-6, 2e-6, 1e-5, 1e-5])[None]
    p[0, 0, 1] = p[0, 1, 0] = 1e-6
    p[0, 0, 2] = p[0, 2, 0] = 2e-6
    # Beams well inside the rim: where a beam becomes tangent the range has no derivative.
    owner = attribute(beams, [x[0, :2].tolist()], grazing=0.8)
    n_own = np.count_nonzero(owner == 0)
    assert 3 <= n_own < 15 if hidden else n_own > 25
    x1, p1 = update_from_beams(x, p, beams, owner, RADIUS_M, 0.0, 8)
    expected = map_estimate(subset(beams, owner == 0), x[0, :2], p[0, :2, :2])
    np.testing.assert_allclose(x1[0, :2], expected, atol=2e-6)
    # The velocity moves through the prior's cross-covariance, and the position tightens.
    assert abs(x1[0, 2] - x[0, 2]) > 1e-4
    # (less so from a few returns than from a whole arc).
    shrink = np.linalg.det(p1[0, :2, :2]) / np.linalg.det(p[0, :2, :2])
    assert 0.55 < shrink < 0.9 if hidden else shrink < 0.5
    np.testing.assert_allclose(p1[0], p1[0].T)
    assert np.all(np.linalg.eigvalsh(p1[0]) > 0)
    # A shared bias (the floor) leaves the position less certain.
    _, p_floor = update_from_beams(x, p, beams, owner, RADIUS_M, 0.0015, 8)
    assert np.trace(p_floor[0, :2, :2]) > np.trace(p1[0, :2, :2])


def test_rows_without_returns_are_unchanged(lidar: SimulatedLidar) -> None:
    beams = beams_of(lidar, [[0.12, 0.0]])
    x = np.array([[0.121, 0.0, 0.0, 0.0], [-0.1, 0.1, 0.01, 0.0]])
    p = np.broadcast_to(np.diag([4e-6, 4e-6, 1e-4, 1e-4]), (2, 4, 4)).copy()
    owner = attribute(beams, x[:, :2].tolist())
    assert np.all(owner != 1)
    x1, p1 = update_from_beams(x, p, beams, owner, RADIUS_M, 0.0015, 3)
    np.testing.assert_array_equal(x1[1], x[1])
    np.testing.assert_array_equal(p1[1], p[1])
    assert abs(x1[0, 0] - 0.12) < 0.0005


def test_the_shift_of_an_update_from_the_agents_own_returns_is_chi_square(
    lidar: SimulatedLidar,
) -> None:
    # The prior is drawn from its own covariance around the truth, the returns are the agent's:
    # the shift's squared Mahalanobis length is then chi-square with 2 degrees of freedom.
    rng = np.random.default_rng(11)
    truth = np.array([0.13, 0.03])
    p = np.diag([4e-6, 2e-6, 1e-4, 1e-4])[None]
    p[0, 0, 1] = p[0, 1, 0] = 1e-6
    d2 = []
    for _ in range(400):
        beams = beams_of(lidar, [truth.tolist()], rng=rng)
        x = np.concatenate([rng.multivariate_normal(truth, p[0, :2, :2]), [0.0, 0.0]])[None]
        owner = attribute(beams, [x[0, :2].tolist()], grazing=0.8)
        x1, p1 = update_from_beams(x, p, beams, owner, RADIUS_M, 0.0, 3)
        d2.append(shift_mahalanobis2(x, p, x1, p1)[0])
    assert 1.7 < np.mean(d2) < 2.3
    assert 0.02 < np.mean(np.asarray(d2) > chi2.ppf(0.95, 2)) < 0.09


TRACKED, IN_FRONT = [0.15, 0.0], [0.131, 0.01]
"""A tracked agent and, 2 cm nearer the sensor and 1 cm aside, an untracked one walking out of
the blob they formed: it hides most of the tracked one, and its returns lie within the range
gate of the tracked one's predicted circle."""


def test_an_untracked_agent_in_front_drags_the_update_outside_the_gate(
    lidar: SimulatedLidar,
) -> None:
    rng = np.random.default_rng(5)
    gate = chi2.ppf(0.999, 2)
    p = np.diag([1.6e-6, 1.6e-6, 4e-6, 4e-6])[None]
    moved, rejected = [], 0
    for _ in range(20):
        beams = beams_of(lidar, [TRACKED, IN_FRONT], rng=rng)
        x = np.array([[*TRACKED, 0.0, 0.0]])
        owner = attribute(beams, [TRACKED], sd_m=0.00125)
        x1, p1 = update_from_beams(x, p, beams, owner, RADIUS_M, 0.0015, 3)
        moved.append(np.hypot(*(x1[0, :2] - TRACKED)))
        rejected += bool(shift_mahalanobis2(x, p, x1, p1)[0] > gate)
    # Taken, the returns would pull the track 3-4 mm towards the agent in front in one scan.
    assert np.median(moved) > 0.003
    assert rejected >= 18


def test_the_tracker_discards_an_update_outside_the_gate(lidar: SimulatedLidar) -> None:
    rng = np.random.default_rng(2)
    tracker = MultiTargetTracker(TrackerParams(beam_update=True))
    detector = DetectorParams()

    def step(t: MultiTargetTracker, k: int, scan: LaserScanData, with_beams: bool) -> None:
        z, cov = detect_agents_with_covariance(scan, AT_ORIGIN, detector)
        beams = BeamScan.from_scan(scan, AT_ORIGIN, SIGMA_M) if with_beams else None
        t.update(z, 0.1 * k, np.zeros(2), scan.range_max_m, cov, beams=beams)

    # The agent alone for 3 s: a confirmed, well-known track, updated from its returns.
    for k in range(30):
        step(tracker, k, lidar.scan([TRACKED], rng=rng, stamp_s=0.1 * k), True)
    assert tracker.counters.values["tracker.beam_updates"] >= 25
    assert tracker.counters.values.get("tracker.beam_updates_rejected", 0) == 0
    # Then the untracked agent is in front of it: the update is discarded, and the track takes
    # its detection exactly as a tracker given no returns does.
    scan = lidar.scan([TRACKED, IN_FRONT], rng=rng, stamp_s=3.0)
    without = copy.deepcopy(tracker)
    step(tracker, 30, scan, True)
    step(without, 30, scan, False)
    assert tracker.counters.values["tracker.beam_updates_rejected"] == 1
    np.testing.assert_array_equal(tracker.tracks(), without.tracks())


def crossing(beam_update: bool, seed: int, lidar: SimulatedLidar) -> tuple[float, float, float]:
    """Two agents that walk through each other in front of the sensor (1 cm apart at 5 s, the
    far one then half hidden). Returns, over the 8 s after both tracks are confirmed: the share
    of samples in which an agent has a track within 2 cm, the largest error of a track within
    5 cm of an agent, and the largest velocity error of such a track."""
    rng = np.random.default_rng(seed)
    start = np.array([[0.06, 0.12], [0.16, 0.06]])
    vel = np.array([[0.012, -0.006], [-0.008, 0.004]])
    tracker = MultiTargetTracker(TrackerParams(beam_update=beam_update))
    detector = DetectorParams()
    tracked, samples, worst, worst_velocity = 0, 0, 0.0, 0.0
    for k in range(100):
        t = 0.1 * k
        truth = start + vel * t
        pose = RobotState(0.0, 0.0, 0.0, 0.0, 0.0, t)
        scan = lidar.scan(truth, pose=pose, rng=rng, stamp_s=t)
        z, cov = detect_agents_with_covariance(scan, pose, detector)
        beams = BeamScan.from_scan(scan, pose, detector.range_noise_sigma_m)
        tracker.update(z, t, pose.position, scan.range_max_m, cov, beams=beams)
        tracks = tracker.tracks()
        if k < 20:
            continue
        xy = np.column_stack([tracks["x"], tracks["y"]])
        v = np.column_stack([tracks["vx"], tracks["vy"]])
        for j in range(2):
            samples += 1
            d = np.hypot(*(xy - truth[j]).T)
            near = d < 0.05
            tracked += bool(np.any(d < 0.02))
            if near.any():
                worst = max(worst, float(d[near].min()))
                i = int(np.flatnonzero(near)[np.argmin(d[near])])
                worst_velocity = max(worst_velocity, float(np.hypot(*(v[i] - vel[j]))))
    return tracked / samples, worst, worst_velocity


@pytest.mark.parametrize("seed", range(1, 7))
def test_agents_walking_through_each_other_keep_their_tracks_and_velocities(
    lidar: SimulatedLidar, seed: int
) -> None:
    # With detections alone the blob of both pulls the tracks together: one follows the blob
    # and the other agent goes without a track. Fitted to the returns each explains, both stay
    # on course (the far one coasts while hidden). With seed 0 the far agent shows too few
    # returns for longer than max_coast_s: its track is deleted and a new one starts 1.6 s later.
    tracked, worst_m, worst_velocity_mps = crossing(True, seed, lidar)
    assert tracked > 0.9
    assert worst_m < 0.015
    assert worst_velocity_mps < 0.01
    tracked, worst_m, worst_velocity_mps = crossing(False, seed, lidar)
    assert tracked < 0.9 or worst_m > 0.015 or worst_velocity_mps > 0.01


def test_without_beams_the_tracker_updates_from_detections(lidar: SimulatedLidar) -> None:
    tracker = MultiTargetTracker(TrackerParams(beam_update=True))
    rng = np.random.default_rng(0)
    for k in range(10):
        scan = lidar.scan([[0.12, 0.0]], rng=rng, stamp_s=0.1 * k)
        z, cov = detect_agents_with_covariance(scan, AT_ORIGIN, DetectorParams())
        tracker.update(z, 0.1 * k, np.zeros(2), 0.2, cov)
    assert len(tracker.tracks()) == 1
    assert "tracker.beam_updates" not in tracker.counters.values
