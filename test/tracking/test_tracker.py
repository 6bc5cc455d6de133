"""Multi-target tracker: association, confirmation, deletion and resets; detect + track."""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

import numpy as np
import pytest

from hdagap_msgs_py.types import TRACK_DTYPE, RobotState
from hdagap_tracking.detection import DetectorParams, detect_agents_with_covariance
from hdagap_tracking.tracker import MultiTargetTracker, TrackerParams

if TYPE_CHECKING:
    from conftest import SimulatedLidar

DT_S = 0.1
SIGMA_M = 0.003
ORIGIN = np.zeros(2)
WIDE_RANGE_M = 10.0
"""A sensor range that sees everything: no miss is explained by range."""


def track_xy(tracks: np.ndarray) -> np.ndarray:
    return np.column_stack([tracks["x"], tracks["y"]])


def by_id(tracks: np.ndarray) -> dict[int, np.ndarray]:
    return {int(t["id"]): t for t in tracks}


def predicted(track: np.ndarray, dt_s: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """A reported track ``dt_s`` ahead under constant velocity, written out by hand."""
    f = np.eye(4) + dt_s * np.eye(4, k=2)
    q_dt = q * np.kron(np.array([[dt_s**3 / 3, dt_s**2 / 2], [dt_s**2 / 2, dt_s]]), np.eye(2))
    state = np.array([track["x"], track["y"], track["vx"], track["vy"]])
    return f @ state, f @ track["cov"] @ f.T + q_dt


def noisy(truth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return truth + rng.normal(0.0, SIGMA_M, truth.shape)


def nearest_ids(tracks: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Id of the track nearest each true centre."""
    d = np.linalg.norm(truth[:, None] - track_xy(tracks)[None], axis=2)
    return tracks["id"][np.argmin(d, axis=1)]


def confirm(
    tracker: MultiTargetTracker, truth: np.ndarray, rng: np.random.Generator, scans: int = 10
) -> float:
    """Feed ``scans`` noisy scans of static agents from t = 0; returns the last stamp."""
    for k in range(scans):
        tracker.update(noisy(truth, rng), k * DT_S, ORIGIN, WIDE_RANGE_M)
    assert len(tracker.tracks()) == len(truth)
    return (scans - 1) * DT_S


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(
    "velocities_mps",
    [[[0.02, 0.0], [0.0, 0.02]], [[0.02, 0.0], [-0.015, 0.0]], [[0.015, 0.01], [-0.01, 0.015]]],
    ids=["perpendicular", "head-on", "oblique"],
)
def test_crossing_agents_keep_their_ids(velocities_mps: list[list[float]], seed: int) -> None:
    # Global nearest neighbour can swap ids while the two are within noise of each other:
    # measured over 200 seeds, 0.5 % of the perpendicular and 2 % of the oblique crossings
    # (0 % head-on); it gets frequent when the relative speed falls to ~0.015 m/s.
    rng = np.random.default_rng(seed)
    vel = np.array(velocities_mps)
    crossing_s = 6.0
    start = -vel * crossing_s  # both pass through the origin at crossing_s
    tracker = MultiTargetTracker()
    ids = None
    for k in range(int(2 * crossing_s / DT_S)):
        t = k * DT_S
        truth = start + vel * t
        tracker.update(noisy(truth, rng), t, ORIGIN, WIDE_RANGE_M)
        tracks = tracker.tracks()
        if k < 5:
            continue
        assert len(tracks) == 2
        if ids is None:
            ids = nearest_ids(tracks, truth)
        rows = by_id(tracks)
        own = np.array([[rows[i]["x"], rows[i]["y"]] for i in ids])
        # Each id stays on its own agent, including while the two are within noise.
        assert np.all(np.linalg.norm(own - truth, axis=1) < 0.012), t
    assert ids is not None and len(set(ids.tolist())) == 2
    assert tracker.counters.values.get("tracker.births") == 2


@pytest.mark.parametrize("confirm_hits", [1, 3, 5])
def test_new_agent_is_reported_after_confirm_hits(confirm_hits: int) -> None:
    rng = np.random.default_rng(10 + confirm_hits)
    tracker = MultiTargetTracker(TrackerParams(confirm_hits=confirm_hits))
    old = np.array([[0.1, 0.0]])
    t = confirm(tracker, old, rng)
    (old_id,) = tracker.tracks()["id"]
    # A second agent 0.12 m away: far outside the first track's gate.
    both = np.array([[0.1, 0.0], [0.1, 0.12]])
    for hit in range(1, confirm_hits + 3):
        t += DT_S
        tracker.update(noisy(both, rng), t, ORIGIN, WIDE_RANGE_M)
        tracks = tracker.tracks()
        assert len(tracks) == (2 if hit >= confirm_hits else 1), hit
        rows = by_id(tracks)
        assert np.hypot(rows[old_id]["x"] - 0.1, rows[old_id]["y"]) < 0.008
        if hit >= confirm_hits:
            (new_id,) = set(rows) - {old_id}
            assert new_id > old_id
            assert np.hypot(rows[new_id]["x"] - 0.1, rows[new_id]["y"] - 0.12) < 0.01
    assert tracker.counters.values["tracker.births"] == 2
    assert tracker.counters.values["tracker.confirmations"] == 2


def test_isolated_birth_is_confirmed_at_once_and_a_crowded_one_waits() -> None:
    rng = np.random.default_rng(21)
    tracker = MultiTargetTracker(TrackerParams(confirm_hits=3, confirm_isolated_m=0.1))
    # Alone in an empty scene: reported at its first scan.
    tracker.update(np.array([[0.3, 0.0]]), 0.0, ORIGIN, WIDE_RANGE_M)
    assert len(tracker.tracks()) == 1
    t = confirm(tracker, np.array([[0.3, 0.0]]), rng)
    # 0.15 m from the track: an agent coming into view, reported at once. 0.08 m from the
    # track (beyond one radius, so not a fragment it explains), and a pair 0.06 m apart far
    # from it: each may be a piece of an agent, and waits for three hits.
    isolated = np.array([[0.3, 0.15]])
    beside = np.array([[0.3, -0.08]])
    pair = np.array([[-0.5, 0.0], [-0.5, 0.06]])
    truth = np.concatenate([[[0.3, 0.0]], isolated, beside, pair])
    reported = []
    for _ in range(3):
        t += DT_S
        tracker.update(noisy(truth, rng), t, ORIGIN, WIDE_RANGE_M)
        reported.append(len(tracker.tracks()))
    assert reported == [2, 2, 5]
    assert tracker.counters.values["tracker.confirmations"] == 5


def test_new_track_starts_at_the_detection_at_rest() -> None:
    prm = TrackerParams(confirm_hits=1, initial_velocity_sigma_mps=0.03)
    tracker = MultiTargetTracker(prm)
    z = np.array([[0.1, -0.02], [0.4, 0.3]])
    r = np.array([[[4e-6, 1e-6], [1e-6, 9e-6]], [[1e-5, 0.0], [0.0, 2e-6]]])
    tracker.update(z, 3.0, ORIGIN, WIDE_RANGE_M, detection_cov_m2=r)
    tracks = tracker.tracks()
    np.testing.assert_array_equal(track_xy(tracks), z)
    np.testing.assert_array_equal(tracks["vx"], 0.0)
    np.testing.assert_array_equal(tracks["vy"], 0.0)
    for track, r_j in zip(tracks, r, strict=True):
        expected = np.zeros((4, 4))
        expected[:2, :2] = r_j
        expected[2, 2] = expected[3, 3] = 0.03**2
        np.testing.assert_array_equal(track["cov"], expected)
    assert tracker.counters.values["tracker.confirmations"] == 2


def test_reported_tracks_are_well_formed() -> None:
    rng = np.random.default_rng(20)
    tracker = MultiTargetTracker(TrackerParams(agent_radius_m=0.07))
    assert tracker.tracks().dtype == TRACK_DTYPE and len(tracker.tracks()) == 0
    confirm(tracker, np.array([[0.1, 0.0], [0.3, 0.3]]), rng)
    tracks = tracker.tracks()
    assert tracks.dtype == TRACK_DTYPE
    np.testing.assert_array_equal(tracks["radius"], 0.07)
    cov = tracks["cov"]
    np.testing.assert_allclose(cov, np.swapaxes(cov, 1, 2), atol=1e-18)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # After ten updates with 3 mm noise the centre is known to a few millimetres.
    assert np.all(np.sqrt(cov[:, [0, 1], [0, 1]]) < SIGMA_M)


def test_a_single_spurious_detection_is_never_reported() -> None:
    rng = np.random.default_rng(21)
    tracker = MultiTargetTracker()
    agent = np.array([[0.1, 0.0]])
    t = confirm(tracker, agent, rng)
    for k in range(20):
        t += DT_S
        # Every other scan a clutter detection somewhere new: a tentative track, then a miss.
        clutter = rng.uniform(-0.5, 0.5, (1, 2)) + np.array([[0.0, 1.0]])
        z = np.vstack([noisy(agent, rng), clutter]) if k % 2 == 0 else noisy(agent, rng)
        tracker.update(z, t, ORIGIN, WIDE_RANGE_M)
        assert len(tracker.tracks()) == 1
    assert tracker.counters.values["tracker.births"] == 11
    assert tracker.counters.values["tracker.confirmations"] == 1


def test_an_isolated_spurious_detection_is_reported_until_its_misses_delete_it() -> None:
    # The price of confirm_isolated_m: clutter far from everything is confirmed at birth.
    rng = np.random.default_rng(22)
    prm = TrackerParams(confirm_isolated_m=0.1)
    tracker = MultiTargetTracker(prm)
    agent = np.array([[0.1, 0.0]])
    t = confirm(tracker, agent, rng)
    t += DT_S
    tracker.update(np.vstack([noisy(agent, rng), [[0.0, 1.0]]]), t, ORIGIN, WIDE_RANGE_M)
    reported = [len(tracker.tracks())]
    for _ in range(prm.max_misses):
        t += DT_S
        tracker.update(noisy(agent, rng), t, ORIGIN, WIDE_RANGE_M)
        reported.append(len(tracker.tracks()))
    assert reported == [2] * prm.max_misses + [1]
    assert tracker.counters.values["tracker.deletions_missed"] == 1


def test_fragment_next_to_a_confirmed_track_starts_no_track() -> None:
    rng = np.random.default_rng(22)
    tracker = MultiTargetTracker()
    agent = np.array([[0.1, 0.0]])
    t = confirm(tracker, agent, rng)
    (agent_id,) = tracker.tracks()["id"]
    # A second blob 3 cm off the agent, inside its radius but far outside the gate.
    for _ in range(10):
        t += DT_S
        z = np.vstack([noisy(agent, rng), agent + np.array([0.0, 0.03])])
        tracker.update(z, t, ORIGIN, WIDE_RANGE_M)
        tracks = tracker.tracks()
        assert tracks["id"].tolist() == [agent_id]
        assert np.hypot(tracks["x"][0] - 0.1, tracks["y"][0]) < 0.005
    assert tracker.counters.values["tracker.births_suppressed"] == 10
    assert tracker.counters.values["tracker.births"] == 1


@pytest.mark.parametrize("max_misses", [1, 3, 5])
def test_visible_track_without_detection_is_deleted_after_max_misses(max_misses: int) -> None:
    rng = np.random.default_rng(30 + max_misses)
    tracker = MultiTargetTracker(TrackerParams(max_misses=max_misses))
    agent = np.array([[0.1, 0.02]])
    sensor_range_m = 0.2
    t = confirm(tracker, agent, rng)
    # Misses that are interrupted by a hit start counting again.
    for _ in range(max_misses - 1):
        t += DT_S
        tracker.update(np.zeros((0, 2)), t, ORIGIN, sensor_range_m)
    t += DT_S
    tracker.update(noisy(agent, rng), t, ORIGIN, sensor_range_m)
    for miss in range(1, max_misses + 1):
        t += DT_S
        tracker.update(np.zeros((0, 2)), t, ORIGIN, sensor_range_m)
        assert len(tracker.tracks()) == (0 if miss == max_misses else 1), miss
    assert tracker.counters.values["tracker.deletions_missed"] == 1
    assert tracker.counters.values.get("tracker.deletions_coasted", 0) == 0


@pytest.mark.parametrize(
    ("hidden_xy_m", "blocker_xy_m", "expect_coast"),
    [
        ((0.19, 0.0), (0.08, 0.0), True),  # directly behind the blocker
        ((0.19, 0.0), (0.0, 0.08), False),  # blocker at 90 degrees: nothing explains the miss
        ((0.13, 0.0), (0.13, 0.07), True),  # beside a detection, as one blob of both
        ((0.245, 0.0), None, True),  # nearest point 0.195 m, within the margin of 0.2 m
        ((0.21, 0.0), None, False),  # nearest point 0.16 m: should be seen
    ],
)
def test_misses_count_only_where_the_agent_should_be_seen(
    hidden_xy_m: tuple[float, float],
    blocker_xy_m: tuple[float, float] | None,
    expect_coast: bool,
) -> None:
    rng = np.random.default_rng(40)
    sensor_range_m = 0.2
    tracker = MultiTargetTracker()
    hidden = np.array([hidden_xy_m])
    visible = np.array([blocker_xy_m]) if blocker_xy_m is not None else np.zeros((0, 2))
    t = confirm(tracker, np.vstack([hidden, visible]), rng)
    hidden_id = nearest_ids(tracker.tracks(), hidden)[0]
    for k in range(1, 30):
        t += DT_S
        tracker.update(noisy(visible, rng), t, ORIGIN, sensor_range_m)
        alive = hidden_id in by_id(tracker.tracks())
        if not expect_coast:
            assert alive == (k < 3), k
        elif abs(k * DT_S - 2.0) > 0.05:
            # Kept until it has coasted max_coast_s (2 s).
            assert alive == (k * DT_S < 2.0), k
    counters = tracker.counters.values
    assert counters.get("tracker.deletions_coasted", 0) == int(expect_coast)
    assert counters.get("tracker.deletions_missed", 0) == int(not expect_coast)
    assert len(tracker.tracks()) == len(visible)


def test_track_out_of_range_coasts_with_its_velocity_then_is_deleted() -> None:
    rng = np.random.default_rng(50)
    tracker = MultiTargetTracker(TrackerParams(max_coast_s=1.5))
    vel = np.array([0.02, -0.01])
    start = np.array([0.5, 0.0])
    for k in range(60):
        tracker.update(noisy(start + vel * k * DT_S, rng)[None], k * DT_S, ORIGIN, 1.0)
    last_hit_s = 59 * DT_S
    (track_id,) = tracker.tracks()["id"]
    for k in range(1, 25):
        t = last_hit_s + k * DT_S
        tracker.update(np.zeros((0, 2)), t, ORIGIN, 0.2)
        tracks = tracker.tracks()
        if k * DT_S < 1.45:
            assert tracks["id"].tolist() == [track_id]
            # Coasting extrapolates the velocity: after 1.4 s the prediction is within a cm.
            truth = start + vel * t
            assert np.hypot(tracks["x"][0] - truth[0], tracks["y"][0] - truth[1]) < 0.01
        elif k * DT_S > 1.55:
            assert len(tracks) == 0
    assert tracker.counters.values["tracker.deletions_coasted"] == 1
    assert tracker.counters.values.get("tracker.deletions_missed", 0) == 0


def test_coasting_track_is_deleted_once_too_uncertain() -> None:
    rng = np.random.default_rng(51)
    q, max_sigma_m = 1e-4, 0.02
    prm = TrackerParams(
        process_noise_q_m2ps3=q, max_coast_s=100.0, max_position_sigma_m=max_sigma_m
    )
    tracker = MultiTargetTracker(prm)
    t = confirm(tracker, np.array([[0.5, 0.0]]), rng)
    last = tracker.tracks()[0]
    alive = []
    for k in range(1, 40):
        tracker.update(np.zeros((0, 2)), t + k * DT_S, ORIGIN, 0.2)
        alive.append(len(tracker.tracks()) == 1)
    # Expected from the last reported covariance, propagated by hand.
    largest_sd = [
        np.sqrt(np.linalg.eigvalsh(predicted(last, k * DT_S, q)[1][:2, :2]).max())
        for k in range(1, 40)
    ]
    expected_alive = np.array(largest_sd) <= max_sigma_m
    assert 3 < np.count_nonzero(expected_alive) < 30
    np.testing.assert_array_equal(alive, expected_alive)
    assert tracker.counters.values["tracker.deletions_uncertain"] == 1
    assert tracker.counters.values.get("tracker.deletions_coasted", 0) == 0


def test_merged_blob_keeps_both_tracks_on_their_agents() -> None:
    # Two overlapping agents 3 cm apart that the detector sees as one blob between them.
    pair = np.array([[0.12, -0.015], [0.12, 0.015]])
    blob_errors = []
    for seed in range(5):
        rng = np.random.default_rng(52 + seed)
        tracker = MultiTargetTracker()
        t = confirm(tracker, pair, rng, scans=20)
        ids = nearest_ids(tracker.tracks(), pair)
        for _ in range(10):
            t += DT_S
            tracker.update(noisy(pair.mean(axis=0, keepdims=True), rng), t, ORIGIN, 0.2)
            rows = by_id(tracker.tracks())
            # The missed one coasts (the blob explains the miss) ...
            assert sorted(rows) == sorted(ids.tolist())
            for track_id, centre in zip(ids, pair, strict=True):
                blob_errors.append(np.hypot(*(track_xy(rows[track_id][None])[0] - centre)))
        for _ in range(5):
            t += DT_S
            tracker.update(noisy(pair, rng), t, ORIGIN, 0.2)
        rows = by_id(tracker.tracks())
        assert sorted(rows) == sorted(ids.tolist())
        for track_id, centre in zip(ids, pair, strict=True):
            assert np.hypot(*(track_xy(rows[track_id][None])[0] - centre)) < 0.01
        assert tracker.counters.values["tracker.births"] == 2
    # ... and the one updated by the blob is not dragged to the blob's centre, 1.5 cm away:
    # its covariance is widened by half the separation (3 mm RMS; 8.5 mm without).
    assert np.sqrt(np.mean(np.square(blob_errors))) < 0.005


def test_well_known_track_keeps_a_detection_from_a_coasted_one() -> None:
    rng = np.random.default_rng(53)
    q = 1e-3
    prm = TrackerParams(process_noise_q_m2ps3=q, max_coast_s=10.0, max_position_sigma_m=1.0)
    tracker = MultiTargetTracker(prm)
    near, far = np.array([[0.08, 0.0]]), np.array([[0.21, 0.0]])
    # The far agent is seen without noise, so that its track does not drift while it coasts:
    # within two radii of the near agent's detections it would make them count as merged.
    for k in range(10):
        tracker.update(np.vstack([noisy(near, rng), far]), k * DT_S, ORIGIN, WIDE_RANGE_M)
    t = 9 * DT_S
    near_id, far_id = nearest_ids(tracker.tracks(), np.vstack([near, far]))
    # Then, directly behind the near one, it is occluded: it coasts for 2.5 s.
    for _ in range(25):
        t += DT_S
        tracker.update(noisy(near, rng), t, ORIGIN, 0.2)
    rows = by_id(tracker.tracks())
    # A detection 2.5 sigma from the near track towards the far one: closer to the far track in
    # Mahalanobis distance, but the near track explains it with a far narrower density.
    prediction = {i: predicted(rows[i], DT_S, q) for i in (near_id, far_id)}
    centre = {i: x[:2] for i, (x, _) in prediction.items()}
    s = {i: p[:2, :2] + SIGMA_M**2 * np.eye(2) for i, (_, p) in prediction.items()}
    z = centre[near_id] + np.array([2.5 * np.sqrt(s[near_id][0, 0]), 0.0])
    d2 = {i: (z - centre[i]) @ np.linalg.solve(s[i], z - centre[i]) for i in s}
    assert d2[far_id] < d2[near_id] < 13.8
    t += DT_S
    tracker.update(z[None], t, ORIGIN, 0.2)
    after = by_id(tracker.tracks())
    # The near track took it (moved towards it); the far one only predicted.
    assert after[near_id]["x"] > centre[near_id][0] + 0.3 * (z[0] - centre[near_id][0])
    assert after[near_id]["cov"][0, 0] < 0.6 * prediction[near_id][1][0, 0]
    np.testing.assert_allclose(track_xy(after[far_id][None])[0], centre[far_id], atol=1e-12)
    np.testing.assert_allclose(after[far_id]["cov"], prediction[far_id][1], rtol=1e-9)


def test_time_going_backwards_resets_the_tracker() -> None:
    rng = np.random.default_rng(60)
    tracker = MultiTargetTracker()
    agents = np.array([[0.1, 0.0], [0.0, 0.15]])
    t = confirm(tracker, agents, rng)
    old_ids = set(tracker.tracks()["id"].tolist())
    old_velocity_var = tracker.tracks()["cov"][:, 2, 2].max()
    # A repeated stamp is not a reset.
    tracker.update(noisy(agents, rng), t, ORIGIN, WIDE_RANGE_M)
    assert "tracker.time_reset" not in tracker.counters.values
    assert set(tracker.tracks()["id"].tolist()) == old_ids
    restart_s = 0.0
    hits = tracker.params.confirm_hits
    for k in range(hits):
        tracker.update(noisy(agents, rng), restart_s + k * DT_S, ORIGIN, WIDE_RANGE_M)
        assert len(tracker.tracks()) == (2 if k == hits - 1 else 0)
    assert tracker.counters.values["tracker.time_reset"] == 1
    new_ids = set(tracker.tracks()["id"].tolist())
    assert min(new_ids) > max(old_ids)
    # Tracks restart at rest: their velocity uncertainty is near the initial one again.
    assert np.all(tracker.tracks()["cov"][:, 2, 2] > 10 * old_velocity_var)
    assert tracker.counters.values["tracker.births"] == 4


def test_ids_are_never_reused() -> None:
    rng = np.random.default_rng(61)
    tracker = MultiTargetTracker()
    lives: list[int] = []
    t = 0.0
    agent = np.array([[0.1, 0.0]])
    for life in range(6):
        for _ in range(5):
            tracker.update(noisy(agent, rng), t, ORIGIN, 0.2)
            t += DT_S
        lives.extend(tracker.tracks()["id"].tolist())
        # Gone: deleted after max_misses scans where it should be visible.
        for _ in range(3):
            tracker.update(np.zeros((0, 2)), t, ORIGIN, 0.2)
            t += DT_S
        assert len(tracker.tracks()) == 0
        if life == 3:
            t = 0.0  # and once the clock restarts
    assert tracker.counters.values["tracker.time_reset"] == 1
    assert len(lives) == 6
    assert lives == sorted(set(lives))


def test_velocity_converges_to_the_true_velocity() -> None:
    rng = np.random.default_rng(70)
    n = 8
    # The paper's agents: each velocity component uniform in +-[0.005, 0.02] m/s.
    vel = rng.choice([-1.0, 1.0], (n, 2)) * rng.uniform(0.005, 0.02, (n, 2))
    start = np.column_stack([0.5 * np.arange(n), np.zeros(n)])
    tracker = MultiTargetTracker()
    errors = []
    for k in range(100):
        t = k * DT_S
        truth = start + vel * t
        tracker.update(noisy(truth, rng), t, ORIGIN, WIDE_RANGE_M)
        if k in (5, 99):
            tracks = tracker.tracks()
            order = np.argsort(tracks["x"])
            est = np.column_stack([tracks["vx"], tracks["vy"]])[order]
            errors.append(np.linalg.norm(est - vel, axis=1))
            velocity_sd = np.sqrt(tracks["cov"][order][:, [2, 3], [2, 3]])
    early, late = errors
    assert np.sqrt(np.mean(late**2)) < 0.003
    assert np.all(late < 0.006)
    assert np.mean(late) < 0.5 * np.mean(early)
    # The reported velocity uncertainty has settled to a few mm/s and covers the error.
    assert np.all(velocity_sd < 0.004)
    assert np.all(late < 3 * np.linalg.norm(velocity_sd, axis=1))


def test_detection_covariances_are_used() -> None:
    rng = np.random.default_rng(80)
    tracker = MultiTargetTracker()
    agent = np.array([[0.3, 0.1]])
    r = np.diag([0.01**2, 0.001**2])[None]
    for k in range(30):
        z = agent + rng.normal(0.0, [0.01, 0.001], (1, 2))
        tracker.update(z, k * DT_S, ORIGIN, WIDE_RANGE_M, detection_cov_m2=r)
    cov = tracker.tracks()["cov"][0]
    assert cov[0, 0] > 20 * cov[1, 1]
    assert abs(tracker.tracks()["y"][0] - 0.1) < 0.002


def drifted_tracks(
    tracker: MultiTargetTracker, starts: np.ndarray, vel_mps: np.ndarray, rng: np.random.Generator
) -> float:
    """Track agents from ``starts`` at ``vel_mps`` for 3 s, then let the tracks coast unseen for
    1 s (a sensor range of zero) while the agents stop: the tracks drift ``vel_mps`` * 1 s
    ahead of them. Returns the last stamp."""
    for k in range(30):
        tracker.update(noisy(starts + vel_mps * k * DT_S, rng), k * DT_S, ORIGIN, WIDE_RANGE_M)
    for k in range(30, 40):
        tracker.update(np.zeros((0, 2)), k * DT_S, ORIGIN, 0.0)
    return 39 * DT_S


@pytest.mark.parametrize("reacquire_m", [0.0, 0.1])
def test_a_track_that_drifted_off_its_agent_is_restarted_where_the_agent_shows(
    reacquire_m: float,
) -> None:
    rng = np.random.default_rng(81)
    tracker = MultiTargetTracker(TrackerParams(reacquire_m=reacquire_m))
    # Two agents 0.5 m apart; the one at x = 0 stopped at 2.9 s, the track coasted on at 5 cm/s.
    starts = np.array([[0.0, 0.0], [0.0, 0.5]])
    vel = np.array([[0.05, 0.0], [0.05, 0.0]])
    stamp = drifted_tracks(tracker, starts, vel, rng)
    before = by_id(tracker.tracks())
    stopped = starts + vel * 29 * DT_S
    # Only the first agent shows again, where it stopped: 5 cm behind its track, outside the gate.
    tracker.update(stopped[:1], stamp + DT_S, ORIGIN, WIDE_RANGE_M)
    after = by_id(tracker.tracks())
    first = min(before, key=lambda i: abs(before[i]["y"]))
    second = next(i for i in before if i != first)
    assert np.hypot(before[first]["x"] - stopped[0, 0], before[first]["y"]) > 0.04
    assert sorted(after) == sorted(before)
    if reacquire_m == 0.0:
        # The old track coasts on as a ghost; the agent's new track is not confirmed yet.
        assert after[first]["x"] > stopped[0, 0] + 0.04
        assert tracker.counters.values["tracker.births"] == 3
    else:
        # The same id, at the detection, at rest, with a new track's covariance.
        restarted = after[first]
        assert (restarted["x"], restarted["y"]) == (stopped[0, 0], stopped[0, 1])
        assert (restarted["vx"], restarted["vy"]) == (0.0, 0.0)
        expected = np.zeros((4, 4))
        expected[:2, :2] = SIGMA_M**2 * np.eye(2)
        expected[2, 2] = expected[3, 3] = TrackerParams().initial_velocity_sigma_mps ** 2
        np.testing.assert_allclose(restarted["cov"], expected, rtol=1e-12, atol=1e-15)
        assert tracker.counters.values["tracker.reacquisitions"] == 1
        assert tracker.counters.values["tracker.births"] == 2
    # The other track, 0.5 m from the detection, coasts on either way.
    assert after[second]["x"] == pytest.approx(before[second]["x"] + before[second]["vx"] * DT_S)


def test_a_detection_beside_a_track_that_was_updated_starts_its_own_track() -> None:
    rng = np.random.default_rng(82)
    tracker = MultiTargetTracker(TrackerParams(reacquire_m=0.1))
    agent = np.array([[0.0, 0.0]])
    stamp = confirm(tracker, agent, rng)
    (track_id,) = tracker.tracks()["id"]
    # The track takes its agent's detection; one 7 cm away (beyond a radius) is another agent.
    tracker.update(np.array([[0.0, 0.0], [0.07, 0.0]]), stamp + DT_S, ORIGIN, WIDE_RANGE_M)
    assert tracker.tracks()["id"].tolist() == [track_id]
    assert abs(tracker.tracks()["x"][0]) < 0.005
    assert tracker.counters.values.get("tracker.reacquisitions", 0) == 0
    assert tracker.counters.values["tracker.births"] == 2


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("agent_radius_m", 0.0),
        ("process_noise_q_m2ps3", -1e-6),
        ("measurement_sigma_m", 0.0),
        ("initial_velocity_sigma_mps", -0.01),
        ("gate_probability", 0.0),
        ("gate_probability", 1.0),
        ("confirm_hits", 0),
        ("max_misses", 0),
        ("max_coast_s", -0.1),
        ("max_position_sigma_m", 0.0),
        ("visibility_margin_m", -0.001),
        ("reacquire_m", -0.01),
        ("confirm_isolated_m", -0.01),
    ],
)
def test_invalid_parameters_are_rejected(field: str, value: float) -> None:
    # The message names the offending field, its bound and its value.
    with pytest.raises(ValueError, match=rf"parameter\(s\): {re.escape(field)} must be .*, got "):
        TrackerParams(**{field: value})


def test_all_invalid_parameters_are_named() -> None:
    with pytest.raises(
        ValueError, match=r"parameter\(s\): confirm_hits must be >= 1, got 0; max_misses must be"
    ):
        TrackerParams(confirm_hits=0, max_misses=-1)


@pytest.mark.parametrize("seed", [0, 1])
def test_detect_and_track_agents_crossing_the_sensor(lidar: SimulatedLidar, seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    # Paper speeds; the third enters the range after 4 s, and three of them end up overlapping.
    start = np.array([[-0.2, 0.1], [0.15, -0.1], [0.05, 0.3], [-0.1, -0.16]])
    vel = np.array([[0.02, -0.005], [-0.005, 0.015], [0.0, -0.02], [0.01, 0.005]])
    robot_vel = np.array([0.005, 0.0])
    tracker = MultiTargetTracker()
    detector = DetectorParams()
    scans_in_range = np.zeros(len(start), dtype=int)
    ids_of_agent: list[set[int]] = [set() for _ in start]
    errors, velocity_errors = [], []
    for k in range(100):
        t = k * DT_S
        truth, robot_xy = start + vel * t, robot_vel * t
        pose = RobotState(robot_xy[0], robot_xy[1], 0.3, robot_vel[0], robot_vel[1], t)
        scan = lidar.scan(truth, pose=pose, rng=rng, stamp_s=t)
        z, cov = detect_agents_with_covariance(scan, pose, detector)
        tracker.update(z, t, robot_xy, scan.range_max_m, cov)
        tracks = tracker.tracks()
        # Well in range: nearest point 3 cm inside the range limit, for long enough to confirm.
        in_range = np.linalg.norm(truth - robot_xy, axis=1) - lidar.radius_m < 0.17
        scans_in_range = np.where(in_range, scans_in_range + 1, 0)
        d = np.linalg.norm(truth[:, None] - track_xy(tracks)[None], axis=2)
        on_agent = d < 0.025
        # No spurious track, none shared by two agents, no agent with two.
        assert np.all(on_agent.sum(axis=0) == 1), t
        assert np.all(on_agent.sum(axis=1) <= 1), t
        for j in np.flatnonzero(scans_in_range >= 6):
            assert on_agent[j].any(), (t, j)
            (i,) = np.flatnonzero(on_agent[j])
            ids_of_agent[j].add(int(tracks["id"][i]))
            errors.append(d[j, i])
            if scans_in_range[j] >= 30:
                velocity_errors.append(np.hypot(*(vel[j] - [tracks["vx"][i], tracks["vy"][i]])))
    assert all(len(ids) == 1 for ids in ids_of_agent)
    assert len(errors) > 300
    assert np.sqrt(np.mean(np.square(errors))) < 0.01
    assert np.sqrt(np.mean(np.square(velocity_errors))) < 0.004
    assert tracker.counters.values["tracker.confirmations"] == 4


def test_track_outside_a_partial_scan_coasts_while_one_inside_is_deleted_on_misses() -> None:
    rng = np.random.default_rng(60)
    tracker = MultiTargetTracker()
    ahead, behind = np.array([0.1, 0.0]), np.array([-0.1, 0.0])
    t = confirm(tracker, np.vstack([ahead, behind]), rng)
    ids = nearest_ids(tracker.tracks(), np.vstack([ahead, behind]))
    forward_half = (-np.pi / 2, np.pi / 2)
    for k in range(1, 10):
        t += DT_S
        tracker.update(np.zeros((0, 2)), t, ORIGIN, 0.2, sensor_sector_rad=forward_half)
        alive = set(by_id(tracker.tracks()))
        assert (ids[0] in alive) == (k < 3), k
        assert ids[1] in alive, k
    assert tracker.counters.values["tracker.deletions_missed"] == 1


def test_track_on_the_edge_of_a_partial_scan_is_not_expected_to_be_seen() -> None:
    rng = np.random.default_rng(61)
    tracker = MultiTargetTracker()
    # Centre 5 degrees inside the sector's edge, but its 0.05 m radius at 0.1 m reaches 30
    # degrees beyond: part of it is outside the scan.
    edge = 0.1 * np.array([[np.cos(np.radians(85)), np.sin(np.radians(85))]])
    t = confirm(tracker, edge, rng)
    for _ in range(10):
        t += DT_S
        tracker.update(np.zeros((0, 2)), t, ORIGIN, 0.2, sensor_sector_rad=(-np.pi / 2, np.pi / 2))
    assert len(tracker.tracks()) == 1
    assert tracker.counters.values.get("tracker.deletions_missed", 0) == 0


@pytest.mark.parametrize("seed", range(5))
def test_agent_walking_out_of_a_tracked_one_gets_its_own_track_at_once(seed: int) -> None:
    # Agent B was hidden behind the tracked agent A (both at paper speeds), walks out through
    # it toward the sensor and now hides A. Its detections leave A's gate within a few scans
    # while still well inside A's radius: a track must start on B then, not only once B is a
    # radius away from A's track (about 2 s later, too late at these distances).
    rng = np.random.default_rng(60 + seed)
    tracker = MultiTargetTracker()
    a0, va = np.array([[0.15, -0.02]]), np.array([-0.005, 0.015])
    for k in range(20):
        tracker.update(noisy(a0 + k * DT_S * va, rng), k * DT_S, ORIGIN, WIDE_RANGE_M)
    assert len(tracker.tracks()) == 1
    t, a = 19 * DT_S, a0 + 19 * DT_S * va
    vb = np.array([-0.03, -0.01])
    for k in range(1, 15):
        t += DT_S
        b = a + k * DT_S * vb
        tracker.update(noisy(b, rng), t, ORIGIN, 0.2)
        if k >= 12:
            # B is 4-5 cm from A (and from where A's track coasts), still inside A's radius.
            assert np.hypot(*(k * DT_S * (vb - va))) < 0.05
            assert np.min(np.hypot(*(track_xy(tracker.tracks()) - b).T)) < 0.01, k
