"""Escape heading: predicted clearances, the heading chosen, and the controller getting a robot
at rest out of a pincer that the SSA alone leaves it standing in."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hdagap_bringup.stack import StackParams
from hdagap_msgs_py.kinematics import UnicycleModel
from hdagap_msgs_py.types import Plan, RobotState, empty_tracks
from hdagap_safety.controller import SafetyController
from hdagap_safety.escape import (
    Escape,
    EscapeParams,
    braking_clearance,
    escape_velocity,
    path_clearance,
    predicted_clearance,
    reversing_clearance,
)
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
    v, clearance, _ = escape_velocity(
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
    v, clearance, _ = escape_velocity(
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


def test_horizon_sees_an_agent_that_closes_slowly() -> None:
    # paper-50 --seed 0 episode 50, 6 s before its collision (positions relative to the robot,
    # which drives south at full speed): the agent 0.133 m to the west closes at 1.8 cm/s and
    # reaches the collision distance (0.05 m) about 7 s later if the robot keeps going, while
    # over the next 4 s it stays 0.069 m away, more than along any other heading.
    state = RobotState(0.0, 0.0, -math.pi / 2, 0.02, 0.0)
    agents_xy = np.array([[-0.061, 0.055], [0.088, -0.037], [-0.133, 0.006], [-0.052, 0.186]])
    agents_vel = np.array([[0.010, -0.016], [-0.015, 0.020], [0.0176, -0.0141], [0.010, 0.010]])
    args = {"v_max_mps": 0.02, "turn_rate_radps": 2.0}

    def closest_approach_12_s(params: EscapeParams) -> float:
        v, _, _ = escape_velocity(
            state, agents_xy, agents_vel, np.array([0.0, -1.0]), params, **args
        )
        heading = np.array([math.atan2(v[1], v[0])])
        return predicted_clearance(
            state, heading, agents_xy, agents_vel, horizon_s=12.0, n_samples=1201, **args
        )[0]

    collision_distance_m = 0.05
    assert closest_approach_12_s(replace(EscapeParams(), horizon_s=4.0)) < collision_distance_m
    assert closest_approach_12_s(EscapeParams()) > collision_distance_m


def _closed_loop_min_distance(
    controller: SafetyController,
    model: UnicycleModel,
    plan: Plan,
    state: RobotState,
    agents: np.ndarray,
    vel: np.ndarray,
    steps: int = 60,
) -> float:
    """Run ``controller`` on exact tracks of agents walking at constant velocity; returns the
    smallest true robot-agent centre distance over ``steps`` control steps."""
    agents, vel = np.atleast_2d(agents).astype(float), np.atleast_2d(vel).astype(float)
    closest = math.inf
    for step in range(steps):
        tracks = empty_tracks(len(agents))
        tracks["x"], tracks["y"] = agents[:, 0], agents[:, 1]
        tracks["vx"], tracks["vy"] = vel[:, 0], vel[:, 1]
        cmd, _ = controller.step(state, plan, tracks, step * DT_S, DT_S)
        state = model.step(state, cmd, DT_S)
        agents = agents + DT_S * vel
        closest = min(closest, float(np.min(np.linalg.norm(agents - state.position, axis=1))))
    return closest


def _escape_north(
    state: RobotState,
    agents_xy: np.ndarray,
    agents_vel: np.ndarray,
    params: EscapeParams,
    model: UnicycleModel,
) -> Escape:
    """:func:`escape_velocity` with north preferred, at ``model``'s limits."""
    limits = model.limits
    return escape_velocity(
        state,
        agents_xy,
        agents_vel,
        np.array([0.0, 1.0]),
        params,
        v_max_mps=limits.v_max_mps,
        turn_rate_radps=limits.yaw_rate_max_radps,
        accel_mps2=limits.accel_max_mps2,
    )


def test_braking_is_an_escape_at_paper_scale_with_the_brake_candidate() -> None:
    # Eight agents on a ring 0.12 m around a robot driving north at full speed, each walking
    # along the ring's tangent at 0.02 m/s, so each moves away from where the robot is now.
    # Every full-speed heading runs between two of them within 8 s (the best passes at 0.098 m,
    # short of clear_m 0.1 m); waiting where it is keeps 0.118 m.
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.02)
    angles = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
    agents_xy = 0.12 * np.column_stack([np.cos(angles), np.sin(angles)])
    agents_vel = 0.02 * np.column_stack([-np.sin(angles), np.cos(angles)])
    heading = _escape_north(state, agents_xy, agents_vel, EscapeParams(), UNICYCLE)
    assert float(np.hypot(*heading.velocity)) == pytest.approx(UNICYCLE.limits.v_max_mps)
    assert heading.clearance_m < EscapeParams().clear_m
    params = replace(EscapeParams(), brake_candidate=True)
    brake = _escape_north(state, agents_xy, agents_vel, params, UNICYCLE)
    assert brake.velocity == pytest.approx([0.0, 0.0]) and not brake.reverse
    assert brake.clearance_m > EscapeParams().clear_m + 0.015


def _pincer_min_distance(escape: bool, brake_candidate: bool = False) -> float:
    """A robot at rest facing +y, with agents closing head-on from ahead and behind, and a plan
    straight ahead. Returns the smallest true distance over 6 s (tracks are exact here)."""
    escape_params = replace(EscapeParams(), enabled=escape, brake_candidate=brake_candidate)
    ssa = replace(SSAParams(), escape=escape_params)
    controller = SafetyController(UNICYCLE, ssa_params=ssa, goal_xy=(0.0, 1.0))
    plan = Plan(0.0, DT_S, np.column_stack([np.zeros(61), 0.019 * DT_S * np.arange(61)]))
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.0)
    agents = np.array([[0.0, 0.09], [0.0, -0.09]])
    vel = np.array([[0.0, -0.02], [0.0, 0.02]])
    closest = _closed_loop_min_distance(controller, UNICYCLE, plan, state, agents, vel)
    assert (controller.counters.values["escape"] > 0) == escape
    return closest


def test_controller_escapes_a_pincer_that_the_ssa_alone_waits_in() -> None:
    collision_distance_m = 0.05
    assert _pincer_min_distance(escape=False) < collision_distance_m
    assert _pincer_min_distance(escape=True) > collision_distance_m
    # Waiting is scored too, and loses: both agents close in on where the robot stands.
    assert _pincer_min_distance(escape=True, brake_candidate=True) > collision_distance_m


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


# --- anticipation (the human-scale profile) ------------------------------------------------------

ETH = get_scenario("eth")
HUMAN_ROBOT = ETH.make_robot_model()
HUMAN_COLLISION_M = ETH.collision_distance_m


def test_path_clearance_is_the_closest_timed_approach() -> None:
    times = np.array([0.0, 1.0, 2.0])
    path = np.column_stack([np.zeros(3), times])  # north at 1 m/s
    # An agent crossing westward meets the path at (0, 2) at t = 2 s, but the robot is there too.
    assert path_clearance(path, times, np.array([[2.0, 2.0]]), np.array([[-1.0, 0.0]])) == 0.0
    # The same agent one second late: at t = 2 s it is still 1 m east of the robot.
    late = path_clearance(path, times, np.array([[3.0, 2.0]]), np.array([[-1.0, 0.0]]))
    assert late == pytest.approx(1.0)
    assert path_clearance(path, times, np.zeros((0, 2)), np.zeros((0, 2))) == math.inf


def test_clearance_growth_asks_more_room_of_later_approaches() -> None:
    times = np.array([0.0, 1.0, 2.0])
    path = np.column_stack([np.zeros(3), times])  # north at 1 m/s
    # Standing agents: one 0.6 m east of the robot now, one 0.85 m east of where it is at
    # t = 2 s. Unweighted the near one binds; at 0.15 m/s of growth the later pass counts
    # 0.3 m less, 0.55 m, and binds instead.
    still = np.zeros((1, 2))
    early, late = np.array([[0.6, 0.0]]), np.array([[0.85, 2.0]])
    assert path_clearance(path, times, early, still, 0.15) == pytest.approx(0.6)
    assert path_clearance(path, times, late, still) == pytest.approx(0.85)
    assert path_clearance(path, times, late, still, 0.15) == pytest.approx(0.55)
    both, both_still = np.vstack([early, late]), np.zeros((2, 2))
    assert path_clearance(path, times, both, both_still) == pytest.approx(0.6)
    assert path_clearance(path, times, both, both_still, 0.15) == pytest.approx(0.55)
    with pytest.raises(ValueError, match="clearance_growth_mps"):
        EscapeParams(clearance_growth_mps=-0.1)


def test_acceleration_limit_lets_a_chasing_agent_close_in() -> None:
    # Robot at rest facing +x, an agent 1 m behind it on the same line walking at 1 m/s. Jumping
    # to 1 m/s keeps the gap at 1 m; accelerating at 1 m/s^2 it closes to 0.5 m at t = 1 s.
    state = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
    args = {"v_max_mps": 1.0, "turn_rate_radps": 2.0, "horizon_s": 3.0, "n_samples": 301}
    agent_xy, agent_vel = np.array([[-1.0, 0.0]]), np.array([[1.0, 0.0]])
    instant = predicted_clearance(state, np.array([0.0]), agent_xy, agent_vel, **args)
    ramped = predicted_clearance(
        state, np.array([0.0]), agent_xy, agent_vel, accel_mps2=1.0, **args
    )
    assert instant[0] == pytest.approx(1.0)
    assert ramped[0] == pytest.approx(0.5, abs=1e-6)


def test_braking_clearance_stops_within_the_braking_distance() -> None:
    # At 1 m/s braking at 1 m/s^2 the robot stops after 0.5 m, 1.2 m short of a still agent.
    state = RobotState(0.0, 0.0, 0.0, 1.0, 0.0)
    clearance = braking_clearance(
        state,
        np.array([[1.7, 0.0]]),
        np.zeros((1, 2)),
        accel_mps2=1.0,
        horizon_s=3.0,
        n_samples=301,
    )
    assert clearance == pytest.approx(1.2, abs=1e-9)


def test_braking_is_the_escape_when_people_cross_just_ahead() -> None:
    # Robot at 1 m/s north; a column of people 0.5 m apart crossing westward 1.3 m ahead at
    # 1.5 m/s, from the robot's line to 5 m east of it. Turning takes 0.8 s at the robot's speed
    # toward them; braking stops it 0.5 m on, 0.8 m short of their line, and lets them pass.
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 1.0)
    xs = np.arange(-4.0, 1.01, 0.5)
    agents_xy = np.column_stack([xs + 4.0, np.full(len(xs), 1.3)])
    agents_vel = np.tile([-1.5, 0.0], (len(xs), 1))
    params = replace(EscapeParams(), clear_m=0.7, anticipation_s=2.0, horizon_s=3.0)
    v, clearance, _ = _escape_north(state, agents_xy, agents_vel, params, HUMAN_ROBOT)
    assert v == pytest.approx([0.0, 0.0])
    assert clearance >= 0.7
    # Without anticipation (and without brake_candidate) there is no braking candidate: it keeps
    # driving somewhere.
    v_old, _, _ = _escape_north(
        state, agents_xy, agents_vel, replace(params, anticipation_s=0.0), HUMAN_ROBOT
    )
    assert float(np.hypot(*v_old)) == pytest.approx(HUMAN_ROBOT.limits.v_max_mps)


def _human_scene_min_distance(
    agent_xy: list[float],
    agent_vel: list[float],
    anticipation_s: float,
    *,
    speed_mps: float = 1.0,
    model: UnicycleModel = HUMAN_ROBOT,
) -> tuple[float, int]:
    """The eth robot at ``speed_mps`` north following a straight plan north, one person
    walking at constant velocity (tracks exact), the human profile's SSA with
    ``anticipation_s``. Returns the smallest true centre distance over 6 s and the number of
    escape steps."""
    profile = StackParams.for_scenario(ETH)
    ssa = replace(profile.ssa, escape=replace(profile.ssa.escape, anticipation_s=anticipation_s))
    controller = SafetyController(model, profile.reference, ssa, goal_xy=(0.0, 20.0))
    plan = Plan(0.0, DT_S, np.column_stack([np.zeros(101), 0.095 * np.arange(101)]))
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, speed_mps)
    closest = _closed_loop_min_distance(
        controller, model, plan, state, np.array(agent_xy), np.array(agent_vel)
    )
    return closest, controller.counters.values["escape"]


@pytest.mark.parametrize(
    ("agent_xy", "agent_vel"),
    [([3.0, 2.0], [-1.5, 0.0]), ([0.0, -2.0], [0.0, 1.8])],
    ids=["crossing", "overtaking"],
)
def test_anticipation_avoids_a_person_the_one_step_ssa_meets(
    agent_xy: list[float], agent_vel: list[float]
) -> None:
    # Crossing: a person 3 m to the right walking west at 1.5 m/s meets the robot's line where
    # the robot will be in 2 s. Overtaking: a person 2 m behind on the robot's line at 1.8 m/s.
    # The SSA's index becomes active about 0.9 m away, too late for a robot that needs 1 s to
    # stop or 0.8 s for a quarter turn; predicting the plan's next 2 s is early enough.
    reactive, _ = _human_scene_min_distance(agent_xy, agent_vel, anticipation_s=0.0)
    anticipating, escape_steps = _human_scene_min_distance(agent_xy, agent_vel, 2.0)
    assert reactive < HUMAN_COLLISION_M
    assert anticipating > HUMAN_COLLISION_M
    assert escape_steps > 0


@pytest.mark.parametrize(("path", "escapes"), [("rollout", True), ("plan", False)])
def test_anticipation_judges_the_path_the_robot_drives(path: str, escapes: bool) -> None:
    # The robot drives east at 1 m/s and the plan turns back west. The plan keeps 1.03 m from a
    # person standing at (1.0, 0.25); the robot, braking while it turns around, passes 0.7 m
    # from them, inside the 0.8 m clearance. Only the rollout sees it.
    profile = StackParams.for_scenario(ETH)
    escape = replace(profile.ssa.escape, anticipation_path=path)
    ssa = replace(profile.ssa, escape=escape)
    controller = SafetyController(HUMAN_ROBOT, profile.reference, ssa, goal_xy=(-20.0, 0.0))
    plan = Plan(0.0, DT_S, np.column_stack([-0.095 * np.arange(31), np.zeros(31)]))
    tracks = empty_tracks(1)
    tracks["x"], tracks["y"] = 1.0, 0.25
    state = RobotState(0.0, 0.0, 0.0, 1.0, 0.0)
    controller.step(state, plan, tracks, 0.0, DT_S)
    assert controller.escaping is escapes


@pytest.mark.parametrize(("growth_mps", "escapes"), [(0.0, False), (0.1, True)])
def test_clearance_growth_escapes_a_pass_that_is_close_but_late(
    growth_mps: float, escapes: bool
) -> None:
    # The robot drives north at 1 m/s on a straight plan; a person stands 0.9 m east of where it
    # will be 1.5 s from now. 0.9 m clears the 0.8 m the escape asks for; 1.5 s ahead, at
    # 0.1 m/s of growth, it counts as 0.75 m and the controller escapes now.
    profile = StackParams.for_scenario(ETH)
    escape = replace(profile.ssa.escape, clearance_growth_mps=growth_mps)
    controller = SafetyController(
        HUMAN_ROBOT, profile.reference, replace(profile.ssa, escape=escape), goal_xy=(0.0, 20.0)
    )
    plan = Plan(0.0, DT_S, np.column_stack([np.zeros(101), 0.1 * np.arange(101)]))
    tracks = empty_tracks(1)
    tracks["x"], tracks["y"] = 0.9, 1.5
    controller.step(RobotState(0.0, 0.0, math.pi / 2, 0.0, 1.0), plan, tracks, 0.0, DT_S)
    assert controller.escaping is escapes


def test_anticipation_leaves_a_clear_plan_alone() -> None:
    # A person walking parallel 3 m to the side never comes near the plan: no escape.
    closest, escape_steps = _human_scene_min_distance([3.0, 0.0], [0.0, 1.5], 2.0)
    assert escape_steps == 0 and closest > 2.9


def test_reversing_clearance_backs_away_after_braking() -> None:
    # From 0.2 m/s forward at 1 m/s^2: stopped after 0.02 m (0.2 s), at -0.5 m/s 0.125 m
    # further back (0.7 s), then 0.5 m/s backwards: 1.255 m behind the start at 3 s.
    state = RobotState(0.0, 0.0, 0.0, 0.2, 0.0)
    args = {"v_min_mps": -0.5, "accel_mps2": 1.0, "horizon_s": 3.0, "n_samples": 301}
    ahead = reversing_clearance(state, np.array([[1.0, 0.0]]), np.zeros((1, 2)), **args)
    assert ahead == pytest.approx(1.0 - 0.02, abs=1e-9)
    behind = reversing_clearance(state, np.array([[-3.0, 0.0]]), np.zeros((1, 2)), **args)
    assert behind == pytest.approx(3.0 - 1.255, abs=1e-9)


def _two_crossing_people_min_distance(model: UnicycleModel) -> tuple[float, bool]:
    """The robot at rest facing north with a plan north; two people side by side walking west
    at 1.5 m/s, 2 m to its right and 0.3 m and 1.1 m ahead of it (they pass its line in 1.3 s):
    standing, driving on and turning away all stay within the 0.8 m clearance of one of them.
    Returns the smallest true centre distance over 6 s and whether the first escape (scored
    on the paths the controller's unicycle drives) backs away."""
    profile = StackParams.for_scenario(ETH)
    controller = SafetyController(model, profile.reference, profile.ssa, goal_xy=(0.0, 20.0))
    plan = Plan(0.0, DT_S, np.column_stack([np.zeros(101), 0.095 * np.arange(101)]))
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.0)
    agents = np.array([[2.0, 0.3], [2.0, 1.1]])
    vel = np.array([[-1.5, 0.0], [-1.5, 0.0]])
    first = escape_velocity(
        state,
        agents,
        vel,
        np.array([0.0, 1.0]),
        profile.ssa.escape,
        v_max_mps=model.limits.v_max_mps,
        turn_rate_radps=model.limits.yaw_rate_max_radps,
        accel_mps2=model.limits.accel_max_mps2,
        v_min_mps=model.limits.v_min_mps,
        heading_paths=controller._heading_paths(state, DT_S),
    )
    closest = _closed_loop_min_distance(controller, model, plan, state, agents, vel)
    return closest, first.reverse


def test_a_robot_that_can_reverse_backs_away_from_people_crossing_just_ahead() -> None:
    # Forward only, it turns away and passes inside the clearance (0.69 m); backing away keeps
    # nearly all of it (0.79 m).
    forward_only = UnicycleModel(replace(HUMAN_ROBOT.limits, v_min_mps=0.0))
    clear_m = StackParams.for_scenario(ETH).ssa.escape.clear_m
    turned, reversed_first = _two_crossing_people_min_distance(forward_only)
    assert not reversed_first and HUMAN_COLLISION_M < turned < clear_m - 0.05
    backed, reversed_first = _two_crossing_people_min_distance(HUMAN_ROBOT)
    assert reversed_first and backed > turned + 0.05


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
        v, clearance, _ = escape_velocity(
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


@pytest.mark.parametrize("model", [HUMAN_ROBOT, UNICYCLE], ids=["human", "paper"])
def test_out_of_reach_never_skips_a_rollout_that_comes_close(model: UnicycleModel) -> None:
    # The anticipation skips its rollout when no agent can come within clear_m of anywhere the
    # robot can drive in the time. Over random scenes (plans of any speed and shape, agents
    # near and far), whenever it skips, the rollout would have found the plan clear.
    rng = np.random.default_rng(3)
    scale = model.limits.v_max_mps  # metres the robot covers in a second
    controller = SafetyController(model, goal_xy=(0.0, 0.0))
    horizon_s, clear_m = 2.0, 0.8 * scale
    skipped = 0
    for _ in range(300):
        speed = rng.uniform(model.limits.v_min_mps, model.limits.v_max_mps)
        yaw = rng.uniform(-np.pi, np.pi)
        state = RobotState(0.0, 0.0, yaw, speed * math.cos(yaw), speed * math.sin(yaw))
        waypoints = np.cumsum(rng.normal(0.0, 0.2 * scale, (31, 2)), axis=0)
        plan = Plan(0.0, DT_S, waypoints)
        n = rng.integers(1, 6)
        agents = rng.uniform(-8 * scale, 8 * scale, (n, 2))
        vel = rng.normal(0.0, 1.5 * scale, (n, 2))
        if controller._out_of_reach(state, agents, vel, horizon_s, clear_m):
            skipped += 1
            path = controller.reference.rollout(state, plan, 0.0, DT_S, 20)
            assert path_clearance(path, DT_S * np.arange(21), agents, vel) > clear_m
    assert 30 < skipped < 270


def test_escape_scores_the_paths_it_is_given() -> None:
    # With anticipation the controller hands escape_velocity the paths its unicycle drives
    # toward each heading, and those are what is scored. A person 2 m ahead walks through the
    # robot's position at 1 m/s (so braking is no escape); every given path stays put except
    # heading 7's (-110 deg), which leaves: it wins, where the turn-then-drive model picks a
    # heading near the robot's own yaw.
    state = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
    params = replace(EscapeParams(), clear_m=0.8, anticipation_s=2.0)
    agents, vel = np.array([[2.0, 0.0]]), np.array([[-1.0, 0.0]])
    times = np.linspace(0.0, 4.0, 5)

    def paths(headings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out = np.zeros((len(headings), len(times), 2))
        out[7, 1:] = [0.0, -3.0]
        return out, times

    kwargs = {"v_max_mps": 1.0, "turn_rate_radps": 2.0, "accel_mps2": 1.0}
    headings = np.linspace(-np.pi, np.pi, params.n_headings, endpoint=False)
    modelled = escape_velocity(state, agents, vel, None, params, **kwargs)
    assert abs(math.atan2(modelled.velocity[1], modelled.velocity[0])) < math.radians(90)
    given = escape_velocity(state, agents, vel, None, params, heading_paths=paths, **kwargs)
    assert given.velocity == pytest.approx([math.cos(headings[7]), math.sin(headings[7])])
    assert given.clearance_m == pytest.approx(2.0)
