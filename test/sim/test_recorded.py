"""Recorded crowds: the packaged EWAP data, its replay on the control grid, and the episodes."""

from __future__ import annotations

import re
from importlib import resources

import numpy as np
import pytest

from hdagap_msgs_py.types import STOP
from hdagap_sim.recorded import (
    ROW_PERIOD_S,
    SEQUENCES,
    WalkIn,
    load_recording,
    replay_grid,
    segment_distance,
)
from hdagap_sim.scenarios import get_scenario
from hdagap_sim.world import CrowdWorld, episode_crossing, walk_in_of


def _readme_counts() -> dict[str, tuple[int, int]]:
    text = resources.files("hdagap_sim").joinpath("data/README.md").read_text()
    rows = re.findall(r"^\| (\w+) \| (\d+) \| (\d+) \|$", text, flags=re.MULTILINE)
    return {name: (int(n_rows), int(n_peds)) for name, n_rows, n_peds in rows}


def test_packaged_data_matches_its_readme() -> None:
    counts = _readme_counts()
    assert set(counts) == set(SEQUENCES)
    for name in SEQUENCES:
        rec = load_recording(name)
        assert (len(rec.time_s), rec.n_pedestrians) == counts[name]
        # Each person's rows are 0.4 s apart.
        same = np.diff(rec.ped_id) == 0
        assert np.allclose(np.diff(rec.time_s)[same], ROW_PERIOD_S)


def test_unknown_sequence_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown recorded crowd 'zara'"):
        load_recording("zara")


@pytest.mark.parametrize("name", SEQUENCES)
def test_replay_grid_interpolates_each_person_between_their_rows(name: str) -> None:
    rec = load_recording(name)
    grid = replay_grid(name, 0.1)
    person = rec.ped_id[len(rec.ped_id) // 2]
    rows = rec.ped_id == person
    t, xy = rec.time_s[rows], rec.xy_m[rows]
    present = []
    for k in range(grid.n_steps):
        ids, pos = grid.at(k)
        assert np.all(np.diff(ids) > 0)
        if person in ids:
            tk = grid.start_s + k * grid.dt_s
            assert t[0] - 1e-9 <= tk <= t[-1] + 1e-9
            expected = [np.interp(tk, t, xy[:, 0]), np.interp(tk, t, xy[:, 1])]
            np.testing.assert_allclose(pos[ids == person][0], expected, atol=1e-9)
            present.append(k)
    # Present on every grid step from the first row to the last, and only then.
    assert present == list(range(present[0], present[-1] + 1))
    assert len(present) == pytest.approx((t[-1] - t[0]) / 0.1 + 1, abs=1)


@pytest.mark.parametrize("name", ["eth", "hotel"])
def test_episodes_draw_start_times_and_directions_deterministically(name: str) -> None:
    sc = get_scenario(name)
    crossings = [episode_crossing(sc, seed) for seed in range(12)]
    assert crossings == [episode_crossing(sc, seed) for seed in range(12)]
    assert len({c.start_step for c in crossings}) == 12
    assert {c.mirrored for c in crossings} == {True, False}
    grid = replay_grid(name, sc.dt_s, walk_in_of(sc))
    for c in crossings:
        start = np.array(c.start_xy_m)
        goal = np.array(c.goal_xy_m)
        ends = {tuple(np.round(start, 6)), tuple(np.round(goal, 6))}
        assert ends == {tuple(np.round(sc.start_xy_m, 6)), tuple(np.round(sc.goal_xy_m, 6))}
        assert c.mirrored == bool(np.allclose(start, sc.goal_xy_m))
        # The start stays clear of people for the first start_clear_s.
        for k in range(c.start_step, c.start_step + round(sc.start_clear_s / sc.dt_s) + 1):
            _, xy = grid.at(k)
            if len(xy):
                assert np.hypot(*(xy - start).T).min() >= sc.spawn_clearance_start_m
        world = CrowdWorld(sc, 7)
        assert world.crossing == episode_crossing(sc, 7)


def test_recorded_world_replays_people_and_checks_collisions_at_robot_plus_person_radius() -> None:
    sc = get_scenario("eth")
    for seed in range(6):
        world = CrowdWorld(sc, seed)
        grid = replay_grid("eth", sc.dt_s, walk_in_of(sc))
        sampled = []
        while world.outcome == "running":
            ids, xy = grid.at(world.crossing.start_step + world.step_index)
            np.testing.assert_array_equal(world.agent_ids, ids)
            np.testing.assert_allclose(world.agent_xy_m, xy)
            if len(xy):
                sampled.append(np.hypot(*(xy - world.robot.position).T).min())
            world.step(STOP)
        ids, xy = world.agent_ids, world.agent_xy_m
        if len(xy):
            sampled.append(np.hypot(*(xy - world.robot.position).T).min())
        # The standing robot: continuous clearance never above the sampled one.
        assert world.min_clearance_m <= min(sampled) - 0.5 + 1e-9
        if world.outcome == "collision":
            assert world.min_clearance_m < 0
        else:
            assert world.outcome == "timeout" and world.min_clearance_m >= 0


def test_an_episode_names_where_in_the_recording_it_begins() -> None:
    sc = get_scenario("eth")
    rec = load_recording("eth")
    matched = 0
    for seed in range(4):
        world = CrowdWorld(sc, seed)
        start = world.recording_start_s
        assert start is not None and rec.time_s.min() <= start <= rec.time_s.max()
        # Everyone recorded at that moment is where the recording puts them then (a person
        # walking in joins before their first row; none is replayed after their last).
        for person, xy in zip(world.agent_ids, world.agent_xy_m, strict=True):
            rows = rec.ped_id == person
            t = rec.time_s[rows]
            assert start <= t.max() + 1e-9
            if t.min() <= start:
                expected = [np.interp(start, t, rec.xy_m[rows, axis]) for axis in (0, 1)]
                np.testing.assert_allclose(xy, expected, atol=1e-9)
                matched += 1
    assert matched >= 10
    assert CrowdWorld(get_scenario("paper-20"), 0).recording_start_s is None


def test_recorded_scan_sees_people_at_their_radius() -> None:
    sc = get_scenario("hotel")
    world = CrowdWorld(sc, 3)
    while np.hypot(*(world.agent_xy_m - world.robot.position).T).min(initial=np.inf) > 6.0:
        world.step(STOP)
    scan = world.scan()
    nearest_m = np.hypot(*(world.agent_xy_m - world.robot.position).T).min()
    hits = np.isfinite(scan.ranges_m)
    assert scan.range_max_m == 8.0 and np.any(hits)
    # The nearest return is the nearest person's surface, 0.3 m before the centre (+- noise).
    assert np.min(scan.ranges_m[hits]) == pytest.approx(nearest_m - 0.3, abs=0.08)


@pytest.mark.parametrize("name", SEQUENCES)
def test_people_who_begin_near_the_crossing_walk_in_from_afar(name: str) -> None:
    sc = get_scenario(name)
    walk_in = walk_in_of(sc)
    assert walk_in is not None and walk_in.clearance_m == 5.0
    rec = load_recording(name)
    plain, walking = replay_grid(name, sc.dt_s), replay_grid(name, sc.dt_s, walk_in)
    assert (walking.start_s, walking.n_steps) == (plain.start_s, plain.n_steps)
    first_step, first_xy = plain.first_rows()
    near = segment_distance(first_xy, sc.start_xy_m, sc.goal_xy_m) < walk_in.clearance_m
    checked = {"walk in": 0, "as recorded": 0}
    for person, k_first, is_near in zip(np.unique(rec.ped_id), first_step, near, strict=True):
        rows = np.flatnonzero(rec.ped_id == person)
        t, xy = rec.time_s[rows], rec.xy_m[rows]
        moves = len(rows) > 1 and bool(np.any(xy[1] != xy[0]))
        if k_first < 110 or checked["walk in" if is_near and moves else "as recorded"] >= 5:
            continue
        steps = [k for k in range(k_first - 105, k_first + 3) if person in walking.at(k)[0]]
        assert steps == list(range(steps[0], k_first + 3))  # present from the walk-in on
        if not (is_near and moves):
            assert steps[0] == k_first
            checked["as recorded"] += 1
            continue
        velocity = (xy[1] - xy[0]) / (t[1] - t[0])
        for k in steps:
            ids, pos = walking.at(k)
            tk = walking.start_s + k * sc.dt_s
            if tk < t[0]:  # on the line of the first 0.4 s, at its speed
                expected = xy[0] + velocity * (tk - t[0])
                np.testing.assert_allclose(pos[ids == person][0], expected, atol=1e-9)
        start_xy = walking.at(steps[0])[1][walking.at(steps[0])[0] == person]
        lead_s = (k_first - steps[0]) * sc.dt_s
        # From the clearance (the first such grid time back), or the longest walk-in.
        assert 0 < lead_s <= walk_in.max_s + 1e-9
        distance = segment_distance(start_xy, sc.start_xy_m, sc.goal_xy_m)[0]
        assert distance >= walk_in.clearance_m - 0.05 or lead_s == pytest.approx(walk_in.max_s)
        checked["walk in"] += 1
    assert checked == {"walk in": 5, "as recorded": 5}
    # From the first row on, everyone is where the plain replay has them.
    for k in range(first_step.max() - 3, first_step.max() + 3):
        (ids_plain, xy_plain), (ids_walking, xy_walking) = plain.at(k), walking.at(k)
        np.testing.assert_array_equal(xy_plain, xy_walking[np.isin(ids_walking, ids_plain)])
    with pytest.raises(ValueError, match="walk-in"):
        WalkIn((0.0, 0.0), (1.0, 0.0), -1.0, 5.0)
