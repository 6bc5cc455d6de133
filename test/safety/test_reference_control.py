"""Trajectory-tracking reference: plan sampling, tracking accuracy, braking."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdagap_msgs_py.kinematics import RobotModel
from hdagap_msgs_py.types import Plan, RobotState
from hdagap_safety.reference import (
    ReferenceController,
    ReferenceParams,
    plan_positions,
    sample_plan,
)
from hdagap_sim.scenarios import get_scenario

DT_S = 0.1
UNICYCLE = get_scenario("paper-20").make_robot_model()
HOLONOMIC = get_scenario("paper-50-holonomic").make_robot_model()
HUMAN_UNICYCLE = get_scenario("eth").make_robot_model()  # reverses at up to 0.5 m/s
MODELS = pytest.mark.parametrize("model", [UNICYCLE, HOLONOMIC], ids=lambda m: m.name)


def test_sample_plan_interpolates_and_holds_the_ends() -> None:
    plan = Plan(10.0, 0.5, np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]]))
    x, v = sample_plan(plan, 10.25)
    np.testing.assert_allclose(x, [0.5, 0.0])
    np.testing.assert_allclose(v, [2.0, 0.0])
    x, v = sample_plan(plan, 10.75)
    np.testing.assert_allclose(x, [1.0, 1.0])
    np.testing.assert_allclose(v, [0.0, 4.0])
    x, v = sample_plan(plan, 9.0)
    np.testing.assert_allclose(x, [0.0, 0.0])
    np.testing.assert_allclose(v, [0.0, 0.0])
    x, v = sample_plan(plan, 12.0)
    np.testing.assert_allclose(x, [1.0, 2.0])
    np.testing.assert_allclose(v, [0.0, 0.0])
    x, v = sample_plan(Plan(0.0, 0.1, np.array([[3.0, 4.0]])), 0.05)
    np.testing.assert_allclose(x, [3.0, 4.0])
    np.testing.assert_allclose(v, [0.0, 0.0])


def test_plan_positions_are_sample_plan_at_many_times() -> None:
    plan = Plan(10.0, 0.5, np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]]))
    times = np.linspace(9.0, 12.0, 31)
    expected = np.array([sample_plan(plan, t)[0] for t in times])
    np.testing.assert_allclose(plan_positions(plan, times), expected, atol=1e-12)
    single = Plan(0.0, 0.1, np.array([[3.0, 4.0]]))
    np.testing.assert_allclose(plan_positions(single, np.array([-1.0, 0.05, 9.0])), [[3, 4]] * 3)


def _track(
    model: RobotModel, plan: Plan, state: RobotState, steps: int
) -> tuple[np.ndarray, RobotState]:
    """Closed loop with ``model.step``; returns the position error after each step."""
    controller = ReferenceController(model)
    errors = []
    for i in range(steps):
        u = controller.control(state, plan, i * DT_S, DT_S)
        lo, hi = model.control_bounds(state, DT_S)
        assert np.all((u >= lo) & (u <= hi))
        state = model.step(state, model.command_from_control(state, u, DT_S), DT_S)
        x_plan, _ = sample_plan(plan, (i + 1) * DT_S)
        errors.append(float(np.hypot(*(state.position - x_plan))))
    return np.array(errors), state


@MODELS
def test_tracks_a_straight_plan(model: RobotModel) -> None:
    # Diagonal at 80 % of the unicycle's top speed (within the holonomic per-axis limit too).
    steps = 300
    speed = 0.016
    heading = math.radians(30.0)
    times = DT_S * np.arange(steps + 1)
    plan = Plan(
        0.0,
        DT_S,
        np.column_stack([speed * math.cos(heading) * times, speed * math.sin(heading) * times]),
    )
    errors, _ = _track(model, plan, RobotState(0.0, 0.0, heading, 0.0, 0.0), steps)
    assert errors[50:].max() < 1e-4
    assert errors.max() < 0.01


@MODELS
def test_tracks_a_curved_plan(model: RobotModel) -> None:
    # Circle of radius 0.2 m at 0.015 m/s, starting at rest, tangent to the heading.
    steps = 600
    radius, speed = 0.2, 0.015
    angle = speed / radius * DT_S * np.arange(steps + 1)
    plan = Plan(
        0.0, DT_S, np.column_stack([radius * np.sin(angle), radius * (1.0 - np.cos(angle))])
    )
    errors, _ = _track(model, plan, RobotState(0.0, 0.0, 0.0, 0.0, 0.0), steps)
    assert errors[50:].max() < 1e-3
    assert errors.max() < 0.01


def test_holonomic_tracks_up_to_its_limits_in_base_link() -> None:
    # Yawed 45 degrees, the holonomic robot drives along odom x at 0.025 m/s: more than v_max
    # (0.02) on that axis of odom, inside the limit on each axis of base_link (0.0177 m/s).
    steps = 300
    speed, yaw = 0.025, math.pi / 4
    assert speed > HOLONOMIC.limits.v_max_mps > speed * math.cos(yaw)
    times = DT_S * np.arange(steps + 1)
    plan = Plan(0.0, DT_S, np.column_stack([speed * times, np.zeros_like(times)]))
    errors, state = _track(HOLONOMIC, plan, RobotState(0.0, 0.0, yaw, 0.0, 0.0), steps)
    assert errors[50:].max() < 1e-4
    assert state.velocity == pytest.approx([speed, 0.0], abs=1e-9)


def test_unicycle_turns_toward_a_plan_behind_it_without_reversing() -> None:
    controller = ReferenceController(UNICYCLE)
    state = RobotState(0.0, 0.0, 0.0, 0.01, 0.0)
    plan = Plan(0.0, DT_S, np.array([[0.0, 0.0], [-0.002, 0.0005], [-0.004, 0.001]]))
    u = controller.control(state, plan, 0.0, DT_S)
    assert u[0] < 0.0  # slows down: the target is behind
    assert u[1] == pytest.approx(UNICYCLE.limits.yaw_rate_max_radps)  # turns left, at the limit


def test_unicycle_follows_a_plan_that_starts_behind_it() -> None:
    # The plan leads the other way: the robot must turn round and then catch up.
    steps = 400
    times = DT_S * np.arange(steps + 1)
    plan = Plan(0.0, DT_S, np.column_stack([-0.015 * times, np.zeros(steps + 1)]))
    errors, state = _track(UNICYCLE, plan, RobotState(0.0, 0.0, 0.0, 0.0, 0.0), steps)
    assert errors[-100:].max() < 1e-3
    assert math.cos(state.yaw_rad) == pytest.approx(-1.0, abs=1e-3)


@MODELS
def test_without_a_plan_the_robot_stops(model: RobotModel) -> None:
    controller = ReferenceController(model)
    yaw = 1.0
    v = model.limits.v_max_mps
    state = RobotState(0.3, -0.2, yaw, v * math.cos(yaw), v * math.sin(yaw))
    for _ in range(10):
        u = controller.control(state, None, 0.0, DT_S)
        state = model.step(state, model.command_from_control(state, u, DT_S), DT_S)
    assert state.speed_mps == pytest.approx(0.0, abs=1e-12)
    assert state.yaw_rad == pytest.approx(yaw)
    assert np.hypot(state.x_m - 0.3, state.y_m + 0.2) < 0.01


def test_brake_stays_within_deceleration_limit() -> None:
    controller = ReferenceController(UNICYCLE)
    state = RobotState(0.0, 0.0, 0.0, 0.02, 0.0)
    u = controller.brake(state, DT_S)
    np.testing.assert_allclose(u, [-UNICYCLE.limits.accel_max_mps2, 0.0])


def test_invalid_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="invalid reference"):
        ReferenceParams(position_time_constant_s=0.0)


def _closed_loop_positions(
    controller: ReferenceController, state: RobotState, plan: Plan | None, t_s: float, steps: int
) -> np.ndarray:
    model = controller.model
    positions = [state.position]
    for k in range(steps):
        u = controller.control(state, plan, t_s + k * DT_S, DT_S)
        state = model.step(state, model.command_from_control(state, u, DT_S), DT_S)
        positions.append(state.position)
    return np.array(positions)


ROLLOUT_PLANS = {
    "ahead": np.column_stack([0.01 * np.arange(31), np.zeros(31)]),
    "hook": np.vstack(
        [
            np.column_stack([0.01 * np.arange(6), np.zeros(6)]),
            [[0.05, 0.01 * k] for k in range(1, 26)],
        ]
    ),
    "behind": np.column_stack([-0.01 * np.arange(31), np.zeros(31)]),
    "short": np.array([[0.0, 0.0], [0.0, 0.01], [0.0, 0.02]]),
    "single": np.array([[0.3, -0.2]]),
}


@pytest.mark.parametrize(
    "model", [UNICYCLE, HUMAN_UNICYCLE, HOLONOMIC], ids=["paper", "human", "holonomic"]
)
@pytest.mark.parametrize("plan_name", sorted(ROLLOUT_PLANS))
@pytest.mark.parametrize(("speed", "yaw"), [(0.0, 0.0), (1.0, 0.3), (-0.4, -2.0)])
def test_rollout_is_the_closed_loop_of_control_and_the_model(
    model: RobotModel, plan_name: str, speed: float, yaw: float
) -> None:
    # Plans scaled to the robot's speed; a start velocity the model may not allow (reversing
    # for the paper's robot, off-axis for the holonomic one) is what a real odometry can report.
    scale = model.limits.v_max_mps / 0.1
    plan = Plan(0.25, DT_S, scale * ROLLOUT_PLANS[plan_name])
    v = speed * model.limits.v_max_mps
    state = RobotState(0.1, -0.2, yaw, v * math.cos(yaw), v * math.sin(yaw), 0.3)
    controller = ReferenceController(model)
    for t_s in (0.3, 0.0, 5.0):  # inside the plan, before it starts, after it ends
        expected = _closed_loop_positions(controller, state, plan, t_s, 20)
        np.testing.assert_allclose(
            controller.rollout(state, plan, t_s, DT_S, 20), expected, atol=1e-12
        )
    np.testing.assert_allclose(
        controller.rollout(state, None, 0.3, DT_S, 5),
        _closed_loop_positions(controller, state, None, 0.3, 5),
        atol=1e-12,
    )


def test_rollout_cuts_the_corner_of_a_plan_behind_the_robot() -> None:
    # The human-scale robot drives east at 1 m/s; the plan goes west from where it is. The
    # unicycle brakes while it turns around and covers 0.3 m east first; the plan never does.
    controller = ReferenceController(HUMAN_UNICYCLE)
    plan = Plan(0.0, DT_S, np.column_stack([-0.095 * np.arange(31), np.zeros(31)]))
    path = controller.rollout(RobotState(0.0, 0.0, 0.0, 1.0, 0.0), plan, 0.0, DT_S, 20)
    assert path.shape == (21, 2)
    assert 0.25 < path[:, 0].max() < 0.4
    assert path[-1, 0] < 0  # turned around and following it by 2 s


@pytest.mark.parametrize("model", [UNICYCLE, HUMAN_UNICYCLE], ids=["paper", "human"])
def test_heading_rollouts_are_the_closed_loop_toward_each_heading(model: RobotModel) -> None:
    controller = ReferenceController(model)
    v = 0.7 * model.limits.v_max_mps
    state = RobotState(0.1, -0.2, 0.4, v * math.cos(0.4), v * math.sin(0.4))
    headings = np.linspace(-np.pi, np.pi, 12, endpoint=False)
    paths = controller.heading_rollouts(state, headings, DT_S, 40)
    assert paths.shape == (12, 41, 2)
    for heading, path in zip(headings, paths, strict=True):
        target = model.limits.v_max_mps * np.array([math.cos(heading), math.sin(heading)])
        s, expected = state, [state.position]
        for _ in range(40):
            u = controller.track_velocity(s, target, DT_S)
            s = model.step(s, model.command_from_control(s, u, DT_S), DT_S)
            expected.append(s.position)
        np.testing.assert_allclose(path, expected, atol=1e-12)
    # Turning round to the heading behind it, it slows and turns first: it never gets as far
    # along the heading as the one straight ahead does.
    ahead, behind = (
        paths[np.argmin(np.abs(headings - 0.4))],
        paths[np.argmin(np.abs(headings + 2.7))],
    )
    assert np.hypot(*(behind[-1] - state.position)) < np.hypot(*(ahead[-1] - state.position))


def test_heading_rollouts_are_for_the_unicycle() -> None:
    with pytest.raises(TypeError, match="unicycle"):
        ReferenceController(HOLONOMIC).heading_rollouts(RobotState(0, 0, 0, 0, 0), [0.0], DT_S, 3)
