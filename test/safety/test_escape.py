"""Escape heading: predicted clearances, the heading chosen, and the controller getting a robot
at rest out of a pincer that the SSA alone leaves it standing in."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hdagap_msgs_py.types import Plan, RobotState, empty_tracks
from hdagap_safety.controller import SafetyController
from hdagap_safety.escape import EscapeParams, escape_velocity, predicted_clearance
from hdagap_safety.ssa import SSAParams
from hdagap_sim.scenarios import get_scenario

DT_S = 0.1
UNICYCLE = get_scenario("paper-20").make_robot_model()


def test_clearance_of_a_still_agent_matches_geometry() -> None:
    state = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
    headings = np.array([0.0, math.pi / 2, math.pi])
    clearance = predicted_clearance(
        state,
        headings,
        np.array([[0.1, 0.0]]),
        np.zeros((1, 2)),
        v_max_mps=0.02,
        turn_rate_radps=math.inf,
        horizon_s=10.0,
        n_samples=101,
    )
    # Straight at it: drives through its centre at t = 5 s; sideways and away: never nearer.
    assert clearance == pytest.approx([0.0, 0.1, 0.1], abs=1e-12)


def test_turning_takes_time_at_the_yaw_rate_limit() -> None:
    # Facing an agent 0.05 m ahead that closes at 0.02 m/s: turning away takes pi / 2 s at
    # 2 rad/s, during which the robot keeps its velocity toward the agent.
    state = RobotState(0.0, 0.0, 0.0, 0.01, 0.0)
    args = {"v_max_mps": 0.02, "horizon_s": 4.0, "n_samples": 401}
    agent_xy, agent_vel = np.array([[0.1, 0.0]]), np.array([[-0.02, 0.0]])
    slow = predicted_clearance(
        state, np.array([math.pi]), agent_xy, agent_vel, turn_rate_radps=2.0, **args
    )
    instant = predicted_clearance(
        state, np.array([math.pi]), agent_xy, agent_vel, turn_rate_radps=math.inf, **args
    )
    assert slow[0] == pytest.approx(0.1 - 0.03 * math.pi / 2, abs=1e-3)
    assert instant[0] == pytest.approx(0.1, abs=1e-9)


def test_no_agents_means_unbounded_clearance_and_the_preferred_direction() -> None:
    state = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
    v, clearance = escape_velocity(
        state,
        np.zeros((0, 2)),
        np.zeros((0, 2)),
        np.array([0.0, 1.0]),
        EscapeParams(),
        v_max_mps=0.02,
        turn_rate_radps=2.0,
    )
    assert clearance == math.inf
    assert v == pytest.approx([0.0, 0.02], abs=1e-12)


def test_overtaking_agent_is_escaped_sideways() -> None:
    # Robot at full speed along +x; an agent 0.08 m behind it on the same line at 0.03 m/s.
    state = RobotState(0.0, 0.0, 0.0, 0.02, 0.0)
    agent_xy, agent_vel = np.array([[-0.08, 0.0]]), np.array([[0.03, 0.0]])
    v, clearance = escape_velocity(
        state,
        agent_xy,
        agent_vel,
        np.array([1.0, 0.0]),
        EscapeParams(),
        v_max_mps=0.02,
        turn_rate_radps=2.0,
    )
    straight = predicted_clearance(
        state,
        np.array([0.0]),
        agent_xy,
        agent_vel,
        v_max_mps=0.02,
        turn_rate_radps=2.0,
        horizon_s=EscapeParams().horizon_s,
        n_samples=EscapeParams().n_samples,
    )[0]
    assert clearance > straight + 0.01
    assert abs(math.atan2(v[1], v[0])) > math.radians(30)
    assert float(np.hypot(*v)) == pytest.approx(0.02)


def _pincer_min_distance(escape: bool) -> float:
    """A robot at rest facing +y, with agents closing head-on from ahead and behind, and a plan
    straight ahead. Returns the smallest true distance over 6 s (tracks are exact here)."""
    ssa = replace(SSAParams(), escape=replace(EscapeParams(), enabled=escape))
    controller = SafetyController(UNICYCLE, ssa_params=ssa, goal_xy=(0.0, 1.0))
    plan = Plan(0.0, DT_S, np.column_stack([np.zeros(61), 0.019 * DT_S * np.arange(61)]))
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.0)
    agents = np.array([[0.0, 0.09], [0.0, -0.09]])
    vel = np.array([[0.0, -0.02], [0.0, 0.02]])
    closest = math.inf
    for step in range(60):
        tracks = empty_tracks(2)
        tracks["x"], tracks["y"] = agents[:, 0], agents[:, 1]
        tracks["vx"], tracks["vy"] = vel[:, 0], vel[:, 1]
        cmd, _ = controller.step(state, plan, tracks, step * DT_S, DT_S)
        state = UNICYCLE.step(state, cmd, DT_S)
        agents = agents + DT_S * vel
        closest = min(closest, float(np.min(np.linalg.norm(agents - state.position, axis=1))))
    assert (controller.counters.values["escape"] > 0) == escape
    return closest


def test_controller_escapes_a_pincer_that_the_ssa_alone_waits_in() -> None:
    collision_distance_m = 0.05
    assert _pincer_min_distance(escape=False) < collision_distance_m
    assert _pincer_min_distance(escape=True) > collision_distance_m


def test_escape_ignores_tracks_that_are_not_finite() -> None:
    controller = SafetyController(UNICYCLE, goal_xy=(0.0, 1.0))
    tracks = empty_tracks(3)
    tracks["x"], tracks["y"] = [0.0, 0.0, np.nan], [0.09, -0.09, 0.0]
    tracks["vy"] = [-0.02, 0.02, np.inf]
    plan = Plan(0.0, DT_S, np.column_stack([np.zeros(11), 0.0019 * np.arange(11)]))
    cmd, info = controller.step(
        RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.0), plan, tracks, 0.0, DT_S
    )
    assert info.infeasible and controller.counters.values["escape"] == 1
    # At rest in the pincer it turns (at the yaw-rate limit) toward a way out, finite throughout.
    assert np.isfinite([cmd.linear_x_mps, cmd.angular_z_radps]).all()
    assert abs(cmd.angular_z_radps) == pytest.approx(UNICYCLE.limits.yaw_rate_max_radps)


def test_escape_keeps_its_heading_among_about_equal_ones() -> None:
    # Robot at rest between two agents coming at it from +y and -y: leaving along +x or -x
    # clears them equally (by symmetry), and neither reaches clear_m within the horizon. The
    # first step picks one; a later step with the other side marginally better keeps it, and
    # only a clearly better side (by more than switch_fraction * clear_m) makes it switch.
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.0)
    params = EscapeParams(horizon_s=4.0, clear_m=0.2, switch_fraction=0.1)
    args = {"v_max_mps": 0.02, "turn_rate_radps": 2.0}
    velocities = np.array([[0.0, -0.02], [0.0, 0.02]])

    def heading(agents: np.ndarray, previous: float | None) -> float:
        v, clearance = escape_velocity(
            state, agents, velocities, None, params, previous_heading_rad=previous, **args
        )
        assert clearance < params.clear_m
        return math.atan2(v[1], v[0])

    symmetric = np.array([[0.0, 0.08], [0.0, -0.08]])
    first = heading(symmetric, None)
    assert abs(math.cos(first)) > 0.9  # out sideways, along +x or -x
    # Shift both agents a little toward the side chosen: the other side is now slightly
    # better, not enough to switch.
    side = math.copysign(1.0, math.cos(first))
    nudged = symmetric + np.array([0.003 * side, 0.0])
    unheld = heading(nudged, None)
    assert math.cos(unheld) * side < 0  # without the previous heading, it would switch
    assert heading(nudged, first) == pytest.approx(first)
    # Shifted far toward the chosen side, the other side wins despite the previous heading.
    assert math.cos(heading(symmetric + np.array([0.04 * side, 0.0]), first)) * side < 0


def test_reset_ends_an_escape_in_progress() -> None:
    controller = SafetyController(UNICYCLE, goal_xy=(0.0, 1.0))
    tracks = empty_tracks(2)
    tracks["x"], tracks["y"] = [0.0, 0.0], [0.09, -0.09]
    tracks["vy"] = [-0.02, 0.02]
    plan = Plan(0.0, DT_S, np.column_stack([np.zeros(11), 0.0019 * np.arange(11)]))
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.0)
    controller.step(state, plan, tracks, 0.0, DT_S)
    assert controller.escaping
    controller.reset()
    assert not controller.escaping
