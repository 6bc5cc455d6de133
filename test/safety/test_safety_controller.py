"""SafetyController: reference + SSA on tracks, counters and the goal stop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdagap_msgs_py.kinematics import RobotModel
from hdagap_msgs_py.types import Plan, RobotState, empty_tracks
from hdagap_safety.controller import SafetyController
from hdagap_sim.scenarios import get_scenario

DT_S = 0.1
UNICYCLE = get_scenario("paper-20").make_robot_model()
HOLONOMIC = get_scenario("paper-50-holonomic").make_robot_model()
MODELS = pytest.mark.parametrize("model", [UNICYCLE, HOLONOMIC], ids=lambda m: m.name)


def _tracks(xy_vel: list[tuple[float, float, float, float]]) -> np.ndarray:
    tracks = empty_tracks(len(xy_vel))
    for row, (x, y, vx, vy) in zip(tracks, xy_vel, strict=True):
        row["x"], row["y"], row["vx"], row["vy"] = x, y, vx, vy
    return tracks


def _north_plan(steps: int, speed_mps: float = 0.02) -> Plan:
    north = speed_mps * DT_S * np.arange(steps + 1)
    return Plan(0.0, DT_S, np.column_stack([np.zeros(steps + 1), north]))


@MODELS
def test_free_space_command_follows_the_plan(model: RobotModel) -> None:
    controller = SafetyController(model)
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.02)
    cmd, info = controller.step(state, _north_plan(10), empty_tracks(), 0.0, DT_S)
    assert not info.modified
    nxt = model.step(state, cmd, DT_S)
    assert nxt.y_m == pytest.approx(0.002)
    assert controller.counters.values == {
        "steps": 1,
        "modified": 0,
        "infeasible": 0,
        "escape": 0,
        "no_plan": 0,
        "goal_stop": 0,
    }


@MODELS
def test_tracks_are_used_by_the_ssa(model: RobotModel) -> None:
    controller = SafetyController(model)
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.02)
    tracks = _tracks([(0.0, 0.1, 0.0, -0.02)])
    cmd, info = controller.step(state, _north_plan(10), tracks, 0.0, DT_S)
    assert info.modified and info.n_active == 1
    assert controller.counters.values["modified"] == 1
    assert model.step(state, cmd, DT_S).velocity[1] < 0.02  # slowed down


def test_infeasible_steps_are_counted() -> None:
    controller = SafetyController(UNICYCLE)
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.0)
    angles = np.deg2rad([10.0, 100.0, 190.0, 280.0])
    tracks = _tracks(
        [
            (0.08 * math.cos(a), 0.08 * math.sin(a), -0.02 * math.cos(a), -0.02 * math.sin(a))
            for a in angles
        ]
    )
    _, info = controller.step(state, _north_plan(10), tracks, 0.0, DT_S)
    assert info.infeasible
    assert controller.counters.values["infeasible"] == 1


@MODELS
def test_no_plan_brakes_and_is_counted(model: RobotModel) -> None:
    controller = SafetyController(model)
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.02)
    for i in range(5):
        cmd, _ = controller.step(state, None, empty_tracks(), i * DT_S, DT_S)
        state = model.step(state, cmd, DT_S)
    assert state.speed_mps == pytest.approx(0.0, abs=1e-12)
    assert controller.counters.values["no_plan"] == 5


@MODELS
def test_goal_stop(model: RobotModel) -> None:
    goal = (0.0, 0.1)
    controller = SafetyController(model, goal_xy=goal, goal_tolerance_m=0.02)
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.0)
    plan = _north_plan(200)  # the plan runs on past the goal
    for i in range(200):
        cmd, _ = controller.step(state, plan, empty_tracks(), i * DT_S, DT_S)
        state = model.step(state, cmd, DT_S)
    assert state.speed_mps == pytest.approx(0.0, abs=1e-12)
    assert math.hypot(state.x_m - goal[0], state.y_m - goal[1]) <= 0.02
    assert controller.counters.values["goal_stop"] > 100


def test_negative_goal_tolerance_is_rejected() -> None:
    with pytest.raises(ValueError, match="goal_tolerance_m"):
        SafetyController(UNICYCLE, goal_tolerance_m=-1.0)
