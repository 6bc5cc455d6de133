"""Peer policies (ORCA, SSA alone) in closed loop with the simulator, and ORCA's drive."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hdagap_bringup.cli import bench_policy_params, main
from hdagap_bringup.peers import PEERS, PeerParams, PeerStack, straight_line_plan
from hdagap_msgs_py.types import RobotState
from hdagap_safety.reference import ReferenceController
from hdagap_sim.scenarios import get_scenario
from hdagap_sim.world import CrowdWorld

DT_S = 0.1


def _head_on(mode: str, robot_model: str, lateral_offset_m: float) -> tuple[CrowdWorld, PeerStack]:
    """The robot drives north to the goal; one agent comes south along its line."""
    scenario = get_scenario(
        "paper-20", n_agents=0, start_xy_m=(0.35, 0.1), max_steps=1000, robot_model=robot_model
    )
    world = CrowdWorld(scenario, seed=0)
    world.agent_xy_m = np.array([[0.35 + lateral_offset_m, 0.75]])
    world.agent_vel_mps = np.array([[0.0, -0.02]])
    world.agent_ids = np.array([100], dtype=np.int64)
    model = scenario.make_robot_model()
    stack = PeerStack(PeerParams.for_scenario(scenario, mode), model, scenario.goal_xy_m, DT_S)
    while world.outcome == "running":
        world.step(stack.step(world.scan(), world.odometry()))
    return world, stack


# SSA alone drives the holonomic robot here: with the forward-only unicycle its constraint has
# no steering term along the line of sight, and a bare SSA brakes to a stop and is run over.
@pytest.mark.parametrize(
    ("mode", "robot_model"),
    [("orca", "unicycle"), ("orca", "holonomic"), ("ssa_only", "holonomic")],
)
@pytest.mark.parametrize("lateral_offset_m", [0.0, 0.01, -0.02])
def test_peer_passes_a_head_on_agent_and_reaches_the_goal(
    mode: str, robot_model: str, lateral_offset_m: float
) -> None:
    world, stack = _head_on(mode, robot_model, lateral_offset_m)
    assert world.outcome == "success"
    # The encounter was real (a straight line would have hit it), and avoided.
    assert 0.0 < world.min_clearance_m < 0.04
    assert stack.tracker.counters.values["tracker.confirmations"] >= 1
    if mode == "ssa_only":
        assert stack.safety is not None and stack.safety.counters.values["modified"] > 0


def test_straight_line_plan_goes_at_full_speed_and_stops_on_the_goal() -> None:
    odom = RobotState(0.0, 0.0, 0.0, 0.0, 0.0, 5.0)
    plan = straight_line_plan(odom, np.array([3.0, 4.0]), 0.02, DT_S)
    assert plan.stamp_s == 5.0 and plan.dt_s == DT_S
    np.testing.assert_allclose(plan.positions_m, [[0.0, 0.0], [0.0012, 0.0016]])
    near = straight_line_plan(odom, np.array([0.0, 0.001]), 0.02, DT_S)
    np.testing.assert_allclose(near.positions_m[-1], [0.0, 0.001])


UNICYCLE = get_scenario("paper-20").make_robot_model()


@settings(max_examples=200, deadline=None)
@given(
    yaw=st.floats(-math.pi, math.pi),
    speed=st.floats(0.0, 0.02),
    direction=st.floats(-math.pi, math.pi),
    magnitude=st.floats(0.0, 0.1),
)
def test_orca_velocity_drives_the_unicycle_within_limits_toward_it(
    yaw: float, speed: float, direction: float, magnitude: float
) -> None:
    # ORCA's output is holonomic: the unicycle turns toward it, drives at its projection.
    state = RobotState(0.0, 0.0, yaw, speed * math.cos(yaw), speed * math.sin(yaw))
    v_des = magnitude * np.array([math.cos(direction), math.sin(direction)])
    u = ReferenceController(UNICYCLE).track_velocity(state, v_des, DT_S)
    lo, hi = UNICYCLE.control_bounds(state, DT_S)
    assert np.all(u >= lo - 1e-12) and np.all(u <= hi + 1e-12)
    cmd = UNICYCLE.command_from_control(state, u, DT_S)
    limits = UNICYCLE.limits
    assert -1e-12 <= cmd.linear_x_mps <= limits.v_max_mps + 1e-12
    assert abs(cmd.angular_z_radps) <= limits.yaw_rate_max_radps
    after = UNICYCLE.step(state, cmd, DT_S)
    error = math.remainder(direction - yaw, 2 * math.pi)
    if magnitude > 1e-3 and 1e-3 < abs(error) < math.pi - 1e-3:
        assert math.copysign(1.0, cmd.angular_z_radps) == math.copysign(1.0, error)
        assert abs(math.remainder(direction - after.yaw_rad, 2 * math.pi)) < abs(error)
    projection = float(np.dot(v_des, [math.cos(yaw), math.sin(yaw)]))
    # Never faster than the projection asks (or than it already was, under the braking limit).
    assert after.speed_mps <= max(min(projection, limits.v_max_mps), speed) + 1e-12
    if projection <= 0.0:
        assert after.speed_mps <= speed + 1e-12


def test_peer_params_follow_the_scenario() -> None:
    paper = PeerParams.for_scenario(get_scenario("paper-20"), "orca")
    assert paper.orca.robot_radius_m == 0.0  # the paper's point robot
    wide = get_scenario("paper-20", collision_distance_m=0.08)
    assert PeerParams.for_scenario(wide, "orca").orca.robot_radius_m == pytest.approx(0.03)
    with pytest.raises(ValueError, match="peer"):
        PeerParams(mode="full")


def test_parameter_files_reach_the_peers_like_full(tmp_path) -> None:
    scenario = get_scenario("paper-50")
    path = tmp_path / "params.yaml"
    path.write_text("safety:\n  ros__parameters:\n    ssa:\n      d_min_m: 0.12\n")
    for mode in PEERS:
        params = bench_policy_params(scenario, mode, [path])
        assert isinstance(params, PeerParams) and params.mode == mode
        assert params.stack.ssa.d_min_m == 0.12
    assert bench_policy_params(scenario, "orca", []) == PeerParams.for_scenario(scenario, "orca")


ARGS = ["bench", "--scenario", "paper-20", "--agents", "10", "--episodes", "3", "--seed", "3"]


@pytest.mark.parametrize("mode", PEERS)
def test_peer_benchmark_is_reproducible_whatever_the_workers(mode: str, tmp_path) -> None:
    docs = []
    for workers in (1, 2):
        path = tmp_path / f"{mode}-{workers}.json"
        args = [*ARGS, "--mode", mode, "--workers", str(workers), "--no-progress"]
        assert main([*args, "--json", str(path)]) == 0
        docs.append(json.loads(path.read_text()))
    one, two = docs
    assert one["mode"] == mode and one["episodes"] == 3
    keys = ("seed", "outcome", "steps", "min_clearance_m")
    assert [{k: e[k] for k in keys} for e in one["per_episode"]] == [
        {k: e[k] for k in keys} for e in two["per_episode"]
    ]
    timed = "orca" if mode == "orca" else "ssa"
    assert one["timing_ms"][timed]["n"] > 0 and one["timing_ms"]["plan_total"]["n"] == 0
    assert one["timing_ms"]["detect_track"]["n"] == one["timing_ms"][timed]["n"]


def test_peers_refuse_the_graph(capsys) -> None:
    assert main([*ARGS, "--mode", "orca", "--graph"]) == 2
    assert "in-process only" in capsys.readouterr().err
