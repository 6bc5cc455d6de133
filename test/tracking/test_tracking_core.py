"""The tracking node's core on bad scans: defined meanings, counted causes, no exception."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from hdagap_bringup.stack import TrackingCore
from hdagap_msgs_py.types import RobotState
from hdagap_tracking.detection import DetectorParams
from hdagap_tracking.tracker import TrackerParams

if TYPE_CHECKING:
    from conftest import SimulatedLidar

AGENT = np.array([[0.1, 0.05]])


def _core() -> TrackingCore:
    return TrackingCore(DetectorParams(), TrackerParams())


def _pose(t: float) -> RobotState:
    return RobotState(0.0, 0.0, 0.0, 0.0, 0.0, t)


def _confirmed(core: TrackingCore, lidar: SimulatedLidar, t0: float = 0.0) -> float:
    """Confirm a track of the static agent; returns the time of the next step."""
    t = t0
    for _ in range(4):
        tracks = core.step(lidar.scan(AGENT, stamp_s=t), _pose(t))
        t = round(t + 0.1, 9)
    assert len(tracks) == 1
    return t


def test_rejected_scans_let_the_tracks_coast(lidar: SimulatedLidar) -> None:
    core = _core()
    t = _confirmed(core, lidar)
    sigma = [float(np.sqrt(core.tracker.tracks()["cov"][0, 0, 0]))]
    # More rejected scans than max_misses: a scan that says nothing counts no miss.
    for k in range(5):
        scan = lidar.scan(AGENT, stamp_s=t)
        bad = (
            replace(scan, ranges_m=np.zeros(0))
            if k % 2
            else replace(scan, angle_increment_rad=math.nan)
        )
        tracks = core.step(bad, _pose(t))
        assert core.last_causes == ("empty_scan",) if k % 2 else ("bad_geometry",)
        assert len(tracks) == 1
        sigma.append(float(np.sqrt(tracks["cov"][0, 0, 0])))
        t = round(t + 0.1, 9)
    assert np.all(np.diff(sigma) > 0)  # predicted only: the uncertainty grows
    assert core.counters.values == {"scan.empty_scan": 2, "scan.bad_geometry": 3}
    assert len(core.step(lidar.scan(AGENT, stamp_s=t), _pose(t))) == 1


def test_the_core_keeps_the_last_scan_s_detections_in_odom(lidar: SimulatedLidar) -> None:
    core = _core()
    t = _confirmed(core, lidar)
    # The robot 0.2 m along x and turned: the detection is in odom, not in the scan's frame.
    pose = RobotState(0.2, 0.0, 0.5 * math.pi, 0.0, 0.0, t)
    core.step(lidar.scan(AGENT, pose=pose, stamp_s=t), pose)
    assert core.last_detections_m.shape == (1, 2)
    np.testing.assert_allclose(core.last_detections_m[0], AGENT[0], atol=0.005)
    scan = lidar.scan(AGENT, pose=pose, stamp_s=round(t + 0.1, 9))
    core.step(replace(scan, ranges_m=np.zeros(0)), pose)
    assert core.last_detections_m.shape == (0, 2)


def test_bad_ranges_are_counted_and_the_agent_still_tracked(lidar: SimulatedLidar) -> None:
    core = _core()
    t = _confirmed(core, lidar)
    scan = lidar.scan(AGENT, stamp_s=t)
    ranges = scan.ranges_m.copy()
    ranges[:40] = np.nan
    ranges[100:110] = -np.inf
    ranges[120:130] = -0.3
    ranges[200:210] = 5.0
    tracks = core.step(replace(scan, ranges_m=ranges, frame_id="laser"), _pose(t))
    assert len(tracks) == 1
    assert np.hypot(tracks["x"][0] - 0.1, tracks["y"][0] - 0.05) < 0.005
    assert core.last_causes == (
        "nan_range",
        "negative_range",
        "beyond_range_max",
        "unexpected_frame",
    )


def test_time_jumping_back_resets_the_tracks(lidar: SimulatedLidar) -> None:
    core = _core()
    t = _confirmed(core, lidar, t0=5.0)
    tracks = core.step(lidar.scan(AGENT, stamp_s=0.0), _pose(0.0))
    assert len(tracks) == 0  # a fresh, tentative track: confirmed only after more scans
    assert core.last_causes == ("time_backwards",)
    assert core.tracker.counters.values["tracker.time_reset"] == 1
    assert _confirmed(core, lidar, t0=0.1) > t - 5.0


def test_non_finite_odometry_coasts(lidar: SimulatedLidar) -> None:
    core = _core()
    t = _confirmed(core, lidar)
    bad = RobotState(math.nan, 0.0, 0.0, 0.0, 0.0, t)
    tracks = core.step(lidar.scan(AGENT, stamp_s=t), bad)
    assert len(tracks) == 1 and np.isfinite(tracks["x"]).all()
    assert core.last_causes == ("odom.non_finite",)
    assert core.counters.values == {"odom.non_finite": 1}


def test_with_beam_updates_the_core_hands_the_tracker_the_scan_s_returns(
    lidar: SimulatedLidar,
) -> None:
    # The robot is turned and displaced: the returns must reach the tracker in odom.
    prm = TrackerParams(beam_update=True)
    core = TrackingCore(DetectorParams(), prm)
    pose = RobotState(0.3, -0.2, 1.0, 0.0, 0.0)
    agent = np.array([[0.38, -0.1]])
    rng = np.random.default_rng(5)
    for k in range(12):
        pose_k = replace(pose, stamp_s=0.1 * k)
        tracks = core.step(lidar.scan(agent, pose=pose_k, rng=rng, stamp_s=0.1 * k), pose_k)
    # Confirmed after confirm_hits scans, updated from its returns in all the others.
    assert core.tracker.counters.values["tracker.beam_updates"] == 12 - prm.confirm_hits
    assert len(tracks) == 1
    assert np.hypot(tracks["x"][0] - 0.38, tracks["y"][0] + 0.1) < 0.003
