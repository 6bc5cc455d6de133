"""Ground-truth tracks for the benchmark's perception ablation (``bench --oracle-tracks``)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from hdagap_bringup.bench import default_params
from hdagap_bringup.cli import main
from hdagap_bringup.episode import run_episode
from hdagap_bringup.oracle import OracleTracking, install, snap_to_truth
from hdagap_bringup.stack import NavigationStack
from hdagap_msgs_py.types import TRACK_DTYPE, LaserScanData, RobotState, VelocityCommand
from hdagap_sim.scenarios import get_scenario
from hdagap_sim.world import CrowdWorld

RADIUS_M = 0.05


@dataclass
class Truth:
    agent_xy_m: np.ndarray
    agent_vel_mps: np.ndarray
    agent_ids: np.ndarray


@dataclass
class FakeCore:
    """A tracking core that returns fixed tracks and counts its calls."""

    tracks: np.ndarray
    calls: int = 0
    timings_s: dict[str, list[float]] = field(default_factory=lambda: {"detect_track": [1e-3]})

    def step(self, scan: LaserScanData, odom: RobotState) -> np.ndarray:
        self.calls += 1
        return self.tracks


def tracks(rows: list[tuple[int, float, float, float, float]]) -> np.ndarray:
    out = np.zeros(len(rows), dtype=TRACK_DTYPE)
    for i, (tid, x, y, vx, vy) in enumerate(rows):
        out[i] = (tid, x, y, vx, vy, RADIUS_M, 1e-4 * np.eye(4))
    return out


def scan(n_beams: int, fov_rad: float, range_max_m: float = 0.2) -> LaserScanData:
    increment = fov_rad / n_beams if fov_rad >= 2 * math.pi else fov_rad / (n_beams - 1)
    angle_min = -math.pi if fov_rad >= 2 * math.pi else -0.5 * fov_rad
    return LaserScanData(0.0, angle_min, increment, 0.0, range_max_m, np.full(n_beams, np.inf))


TRUTH = Truth(
    agent_xy_m=np.array([[0.1, 0.0], [-0.2, 0.0], [0.0, 0.26], [1.0, 1.0]]),
    agent_vel_mps=np.array([[0.01, 0.0], [0.0, 0.02], [-0.01, -0.01], [0.0, 0.0]]),
    agent_ids=np.array([4, 5, 6, 7]),
)
ROBOT = RobotState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_in_range_reports_every_agent_the_lidar_could_reach_exactly() -> None:
    core = FakeCore(tracks([]))
    oracle = OracleTracking(core, TRUTH, "in_range", RADIUS_M)
    out = oracle.step(scan(360, 2 * math.pi), ROBOT)
    # The third agent's nearest point is 0.21 m away: beyond the 0.2 m range, like the fourth.
    assert out["id"].tolist() == [4, 5]
    np.testing.assert_array_equal(np.column_stack([out["x"], out["y"]]), TRUTH.agent_xy_m[:2])
    np.testing.assert_array_equal(np.column_stack([out["vx"], out["vy"]]), TRUTH.agent_vel_mps[:2])
    assert np.all(out["cov"] == 0) and np.all(out["radius"] == RADIUS_M)
    assert core.calls == 1  # the tracker still runs, for its counters and timings
    assert oracle.timings_s is core.timings_s


def test_in_range_keeps_to_a_partial_scans_sector() -> None:
    oracle = OracleTracking(FakeCore(tracks([])), TRUTH, "in_range", RADIUS_M)
    forward = scan(181, math.pi)
    assert oracle.step(forward, ROBOT)["id"].tolist() == [4]
    # Turned around, the same sector sees the agent behind instead.
    back = RobotState(0.0, 0.0, math.pi, 0.0, 0.0, 0.0)
    assert oracle.step(forward, back)["id"].tolist() == [5]


def test_state_moves_tracks_onto_their_agents_and_leaves_strays() -> None:
    tracked = tracks([(1, 0.11, 0.01, 0.0, 0.0), (2, -0.17, 0.0, 0.005, 0.0), (3, 0.5, 0.5, 0, 0)])
    out = snap_to_truth(tracked, TRUTH.agent_xy_m, TRUTH.agent_vel_mps, RADIUS_M, position=True)
    np.testing.assert_array_equal(out["id"], [1, 2, 3])
    np.testing.assert_allclose(np.column_stack([out["x"], out["y"]])[:2], TRUTH.agent_xy_m[:2])
    np.testing.assert_allclose(np.column_stack([out["vx"], out["vy"]])[:2], TRUTH.agent_vel_mps[:2])
    assert out[2] == tracked[2]  # 0.5 m from every agent: not anyone's
    np.testing.assert_array_equal(out["cov"], tracked["cov"])
    assert tracked["x"][0] == 0.11  # the tracker's table is not modified


def test_velocity_replaces_the_velocity_only() -> None:
    tracked = tracks([(1, 0.11, 0.01, 0.0, 0.0)])
    oracle = OracleTracking(FakeCore(tracked), TRUTH, "velocity", RADIUS_M)
    out = oracle.step(scan(360, 2 * math.pi), ROBOT)
    assert (out["x"][0], out["y"][0]) == (0.11, 0.01)
    assert (out["vx"][0], out["vy"][0]) == (0.01, 0.0)


def test_unknown_oracle_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="oracle mode"):
        OracleTracking(FakeCore(tracks([])), TRUTH, "truth", RADIUS_M)
    scenario = get_scenario("paper-20", n_agents=2, max_steps=5)
    with pytest.raises(ValueError, match="oracle_tracks"):
        run_episode(scenario, 0, default_params(scenario, "full"), oracle_tracks="perfect")


def test_installed_oracle_feeds_the_stack_truth_from_the_first_scan() -> None:
    scenario = get_scenario("paper-20")
    world = CrowdWorld(scenario, 3)
    stack = NavigationStack(
        default_params(scenario, "full"), scenario.make_robot_model(), world.goal_xy_m, 0.1
    )
    install(stack, world, "in_range", scenario.agent_radius_m)
    for _ in range(3):
        reach = scenario.sensor_range_m + scenario.agent_radius_m
        near = np.hypot(*(world.agent_xy_m - world.robot.position).T) < reach
        stack.step(world.scan(), world.odometry())
        # The tracker confirms a track after three scans; truth is there at once.
        assert near.any()
        assert sorted(stack.tracks["id"].tolist()) == sorted(world.agent_ids[near].tolist())
        world.step(VelocityCommand(0.0, 0.0))
    assert len(stack.timings_s["detect_track"]) == 3  # the tracker still ran on every scan
    assert stack.tracker.counters.values["tracker.births"] > 0


def test_bench_records_the_oracle_and_refuses_it_through_the_graph(tmp_path, capsys) -> None:
    args = ["bench", "--scenario", "paper-20", "--agents", "8", "--episodes", "2", "--seed", "3"]
    path = tmp_path / "oracle.json"
    code = main([*args, "--no-progress", "--oracle-tracks", "in_range", "--json", str(path)])
    assert code == 0
    report = json.loads(path.read_text())
    assert report["oracle_tracks"] == "in_range"
    assert "--oracle-tracks in_range" in report["command"]
    assert "ground-truth tracks" in capsys.readouterr().out
    # `episode --index` replays the same oracle episode.
    e = report["per_episode"][1]
    main(["episode", *args[1:5], "--seed", "3", "--index", "1", "--oracle-tracks", "in_range"])
    printed = capsys.readouterr().out
    assert f"episode 1: {e['outcome']}" in printed and f"after {e['steps']} steps" in printed
    assert main([*args, "--graph", "--oracle-tracks", "state"]) == 2
    assert "in-process only" in capsys.readouterr().err


def test_held_gives_each_tracked_agent_once_exactly_and_drops_ghosts() -> None:
    # Two tracks on agent 4 (a duplicate), one on agent 6 (beyond the range: held all the
    # same), one near nobody (a ghost); agent 5 is within range but has no track.
    tracked = tracks(
        [
            (1, 0.11, 0.01, 0.0, 0.0),
            (2, 0.0, 0.27, 0.0, 0.0),
            (3, 0.5, 0.5, 0, 0),
            (9, 0.09, 0, 0, 0),
        ]
    )
    oracle = OracleTracking(FakeCore(tracked), TRUTH, "held", RADIUS_M)
    out = oracle.step(scan(360, 2 * math.pi), ROBOT)
    assert out["id"].tolist() == [4, 6]
    np.testing.assert_array_equal(np.column_stack([out["x"], out["y"]]), TRUTH.agent_xy_m[[0, 2]])
    np.testing.assert_array_equal(
        np.column_stack([out["vx"], out["vy"]]), TRUTH.agent_vel_mps[[0, 2]]
    )
    assert np.all(out["cov"] == 0) and np.all(out["radius"] == RADIUS_M)
    nothing_held = OracleTracking(FakeCore(tracks([])), TRUTH, "held", RADIUS_M)
    assert len(nothing_held.step(scan(360, 2 * math.pi), ROBOT)) == 0


def test_visible_gives_the_agents_the_beams_meet_and_leaves_the_hidden_out() -> None:
    # Agent 4 at 0.1 m hides agent 8 straight behind it (0.2 m, its nearest point within range);
    # agent 5 is in plain sight, 6 and 7 are beyond the range.
    truth = Truth(
        agent_xy_m=np.vstack([TRUTH.agent_xy_m, [[0.2, 0.0]]]),
        agent_vel_mps=np.vstack([TRUTH.agent_vel_mps, [[0.0, -0.01]]]),
        agent_ids=np.append(TRUTH.agent_ids, 8),
    )
    full = scan(360, 2 * math.pi)
    visible = OracleTracking(FakeCore(tracks([])), truth, "visible", RADIUS_M).step(full, ROBOT)
    assert visible["id"].tolist() == [4, 5]
    np.testing.assert_array_equal(
        np.column_stack([visible["vx"], visible["vy"]]), truth.agent_vel_mps[:2]
    )
    assert np.all(visible["cov"] == 0)
    # in_range reaches the hidden one too.
    in_range = OracleTracking(FakeCore(tracks([])), truth, "in_range", RADIUS_M).step(full, ROBOT)
    assert in_range["id"].tolist() == [4, 5, 8]
    # Seen from beside the pair, both show; a forward half scan turned away shows neither of them.
    beside = RobotState(0.15, -0.12, 0.0, 0.0, 0.0, 0.0)
    beside_ids = OracleTracking(FakeCore(tracks([])), truth, "visible", RADIUS_M).step(full, beside)
    assert {4, 8} <= set(beside_ids["id"].tolist())
    away = RobotState(0.0, 0.0, math.pi, 0.0, 0.0, 0.0)
    forward = scan(181, math.pi)
    turned = OracleTracking(FakeCore(tracks([])), truth, "visible", RADIUS_M).step(forward, away)
    assert turned["id"].tolist() == [5]
