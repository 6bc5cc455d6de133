"""ORCA through RVO2: the robot's velocity among non-reactive tracked agents."""

from __future__ import annotations

import numpy as np
import pytest

from hdagap_baselines.orca import ORCAParams, orca_velocity, preferred_velocity
from hdagap_msgs_py.types import empty_tracks

DT_S = 0.1
V_MAX = 0.02
NORTH = np.array([0.0, V_MAX])


def _tracks(rows: list[tuple[float, float, float, float]], radius_m: float = 0.05) -> np.ndarray:
    tracks = empty_tracks(len(rows))
    for track, (x, y, vx, vy) in zip(tracks, rows, strict=True):
        track["x"], track["y"], track["vx"], track["vy"], track["radius"] = x, y, vx, vy, radius_m
    return tracks


def test_free_space_keeps_the_preferred_velocity() -> None:
    far = _tracks([(10.0, 10.0, 0.0, -0.02)])
    for tracks in (empty_tracks(), far):
        result = orca_velocity(np.zeros(2), NORTH, NORTH, tracks, V_MAX, DT_S, ORCAParams())
        np.testing.assert_allclose(result.velocity, NORTH, atol=1e-7)
        assert not result.infeasible
    assert orca_velocity(np.zeros(2), NORTH, NORTH, far, V_MAX, DT_S, ORCAParams()).n_neighbors == 0


@pytest.mark.parametrize("origin", [np.zeros(2), np.array([123.4, -56.7])])
def test_head_on_agent_deflects_the_robot_and_slows_it(origin: np.ndarray) -> None:
    # Closing at 0.04 m/s from 0.1 m: the combined radius (0.07 m) is hit within ORCA's horizon.
    # Far from the origin too: RVO2 is float32, the robot-centred frame keeps the precision.
    tracks = _tracks([(origin[0] + 0.001, origin[1] + 0.1, 0.0, -0.02)])
    result = orca_velocity(origin, NORTH, NORTH, tracks, V_MAX, DT_S, ORCAParams())
    assert result.n_neighbors == 1 and not result.infeasible
    assert result.velocity[1] < 0.5 * V_MAX
    assert np.hypot(*result.velocity) <= V_MAX * (1 + 1e-6)
    # Out of the way by ORCA's half share: the closest approach within the horizon grows.
    rel_p = np.array([0.001, 0.1])

    def closest_m(v: np.ndarray) -> float:
        rel_v = v - np.array([0.0, -0.02])
        t = np.clip(rel_p @ rel_v / (rel_v @ rel_v), 0.0, ORCAParams().time_horizon_s)
        return float(np.hypot(*(rel_p - t * rel_v)))

    assert closest_m(result.velocity) > closest_m(NORTH) + 0.02


def test_the_half_share_converges_when_the_agent_does_not_react() -> None:
    # The crowd ignores the robot: stepping the robot alone with ORCA's velocity, the agent
    # moving on regardless, the robot still never comes within the collision distance.
    robot, velocity = np.zeros(2), NORTH.copy()
    agent, agent_v = np.array([0.002, 0.25]), np.array([0.0, -0.02])
    closest = np.inf
    for _ in range(200):
        tracks = _tracks([(*agent, *agent_v)])
        velocity = orca_velocity(robot, velocity, NORTH, tracks, V_MAX, DT_S, ORCAParams()).velocity
        robot, agent = robot + velocity * DT_S, agent + agent_v * DT_S
        closest = min(closest, float(np.hypot(*(robot - agent))))
    assert 0.05 < closest < 0.1
    assert robot[1] > agent[1]  # passed it


def test_surrounded_robot_reports_infeasible() -> None:
    angles = np.deg2rad([0.0, 90.0, 180.0, 270.0])
    rows = [
        (0.06 * np.cos(a), 0.06 * np.sin(a), -0.02 * np.cos(a), -0.02 * np.sin(a)) for a in angles
    ]
    result = orca_velocity(np.zeros(2), NORTH, NORTH, _tracks(rows), V_MAX, DT_S, ORCAParams())
    assert result.infeasible and result.n_neighbors == 4


def test_preferred_velocity_points_at_the_goal_and_stops_on_it() -> None:
    far = preferred_velocity(np.zeros(2), np.array([3.0, 4.0]), 0.02, DT_S)
    np.testing.assert_allclose(far, [0.012, 0.016])
    near = preferred_velocity(np.zeros(2), np.array([0.0, 0.001]), 0.02, DT_S)
    np.testing.assert_allclose(near, [0.0, 0.01])  # arrives in one step, not past it
    np.testing.assert_allclose(preferred_velocity(np.ones(2), np.ones(2), 0.02, DT_S), [0.0, 0.0])


def test_bad_parameters_are_rejected() -> None:
    with pytest.raises(ValueError):
        ORCAParams(time_horizon_s=0.0)
    with pytest.raises(ValueError):
        ORCAParams(safety_margin_m=-0.01)
    with pytest.raises(ValueError):
        orca_velocity(np.zeros(2), NORTH, NORTH, empty_tracks(), 0.0, DT_S, ORCAParams())
