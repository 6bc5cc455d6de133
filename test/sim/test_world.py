"""Crowd world: seeding, agent sampling, respawn, continuous collision and episode outcomes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdagap_msgs_py.types import STOP, VelocityCommand
from hdagap_sim.scenarios import Scenario, get_scenario
from hdagap_sim.world import GROUND_TRUTH_DTYPE, CrowdWorld

FORWARD = VelocityCommand(linear_x_mps=0.02)


def _empty_world(**overrides: object) -> CrowdWorld:
    """A world without agents (add them by setting the arrays), robot at rest at the origin."""
    params: dict[str, object] = {"n_agents": 0, "start_xy_m": (0.0, 0.0)}
    params.update(overrides)
    return CrowdWorld(get_scenario("paper-20", **params), seed=0)


def _set_agents(world: CrowdWorld, xy_m: list[list[float]], vel_mps: list[list[float]]) -> None:
    world.agent_xy_m = np.array(xy_m, dtype=float)
    world.agent_vel_mps = np.array(vel_mps, dtype=float)
    world.agent_ids = np.arange(100, 100 + len(xy_m), dtype=np.int64)


def _run(world: CrowdWorld, n_steps: int, *, scan_every_step: bool) -> None:
    for k in range(n_steps):
        world.step(VelocityCommand(0.02, 0.0, 0.5 * math.sin(0.05 * k)))
        if scan_every_step:
            world.scan()


def _no_collision(scenario_name: str = "paper-50") -> Scenario:
    # Collisions would end the episode early; these tests are about the crowd, not the robot.
    return get_scenario(scenario_name, collision_distance_m=0.0)


def test_initial_robot_state() -> None:
    sc = get_scenario("paper-50")
    world = CrowdWorld(sc, seed=3)
    odom = world.odometry()
    assert (odom.x_m, odom.y_m) == sc.start_xy_m
    assert odom.yaw_rad == sc.start_yaw_rad
    assert odom.speed_mps == 0.0
    assert world.step_index == 0
    assert world.time_s == 0.0
    assert world.outcome == "running"
    assert len(world.agent_xy_m) == 50


def test_same_seed_same_crowd_after_200_steps_regardless_of_scans() -> None:
    a = CrowdWorld(_no_collision(), seed=11)
    b = CrowdWorld(_no_collision(), seed=11)
    _run(a, 200, scan_every_step=True)
    _run(b, 200, scan_every_step=False)
    np.testing.assert_array_equal(a.agent_xy_m, b.agent_xy_m)
    np.testing.assert_array_equal(a.agent_vel_mps, b.agent_vel_mps)
    np.testing.assert_array_equal(a.agent_ids, b.agent_ids)
    assert a.robot == b.robot
    assert a.agent_ids.max() >= 50, "the run should include respawns"


def test_same_seed_same_scans() -> None:
    a = CrowdWorld(_no_collision(), seed=2)
    b = CrowdWorld(_no_collision(), seed=2)
    _run(a, 20, scan_every_step=False)
    _run(b, 20, scan_every_step=False)
    np.testing.assert_array_equal(a.scan().ranges_m, b.scan().ranges_m)


def test_different_seed_different_crowd() -> None:
    a = CrowdWorld(_no_collision(), seed=11)
    b = CrowdWorld(_no_collision(), seed=12)
    _run(a, 200, scan_every_step=False)
    _run(b, 200, scan_every_step=False)
    assert not np.allclose(a.agent_xy_m, b.agent_xy_m)


def test_velocity_components_uniform_in_band_with_random_sign() -> None:
    sc = get_scenario("paper-20", n_agents=4000)
    vel = CrowdWorld(sc, seed=0).agent_vel_mps
    speed = np.abs(vel)
    assert speed.min() >= sc.speed_min_mps
    assert speed.max() <= sc.speed_max_mps
    # Uniform on [0.005, 0.02]: mean 0.0125, std 0.015 / sqrt(12); signs balanced per axis.
    assert speed.mean() == pytest.approx(0.0125, rel=0.02)
    assert speed.std() == pytest.approx(0.015 / math.sqrt(12), rel=0.03)
    assert np.all(np.abs((vel > 0).mean(axis=0) - 0.5) < 0.03)
    # Components are independent: the signs of x and y are uncorrelated.
    assert abs(np.corrcoef(np.sign(vel[:, 0]), np.sign(vel[:, 1]))[0, 1]) < 0.05


def test_initial_agents_in_field_and_clear_of_start() -> None:
    # Start in the middle of the field so that the clearance actually excludes area.
    sc = get_scenario("paper-20", n_agents=3000, start_xy_m=(0.1, 0.2))
    world = CrowdWorld(sc, seed=5)
    xy = world.agent_xy_m
    assert (xy[:, 0] >= sc.field_x_m[0]).all() and (xy[:, 0] <= sc.field_x_m[1]).all()
    assert (xy[:, 1] >= sc.field_y_m[0]).all() and (xy[:, 1] <= sc.field_y_m[1]).all()
    dist = np.hypot(*(xy - np.array(sc.start_xy_m)).T)
    assert dist.min() >= sc.spawn_clearance_start_m
    # Rejection sampling keeps the rest uniform: the band just outside the clearance is populated.
    assert (dist < sc.spawn_clearance_start_m + 0.05).sum() > 20
    assert len(np.unique(world.agent_ids)) == 3000


def test_respawn_keeps_count_respects_clearance_and_gives_fresh_ids() -> None:
    world = _empty_world()
    sc = world.scenario
    n = 40
    # Every agent sits just inside the right edge, moving out; the robot stands at the origin.
    _set_agents(
        world, [[sc.field_x_m[1] - 1e-4, y] for y in np.linspace(-0.9, 0.9, n)], [[0.02, 0.0]] * n
    )
    old_ids = set(world.agent_ids.tolist())
    world.step(STOP)
    assert len(world.agent_xy_m) == n
    assert not old_ids & set(world.agent_ids.tolist())
    assert len(set(world.agent_ids.tolist())) == n
    dist = np.hypot(*(world.agent_xy_m - world.robot.position).T)
    assert dist.min() >= sc.respawn_clearance_robot_m
    xy = world.agent_xy_m
    assert (xy[:, 0] >= sc.field_x_m[0]).all() and (xy[:, 0] <= sc.field_x_m[1]).all()
    speed = np.abs(world.agent_vel_mps)
    assert speed.min() >= sc.speed_min_mps and speed.max() <= sc.speed_max_mps


def test_only_departed_agents_respawn() -> None:
    world = _empty_world()
    _set_agents(world, [[0.5, 0.5], [0.9499, 0.0]], [[0.01, 0.0], [0.01, 0.0]])
    world.step(STOP)
    assert world.agent_ids[0] == 100
    assert world.agent_xy_m[0] == pytest.approx([0.501, 0.5])
    assert world.agent_ids[1] not in (100, 101)


def test_agents_move_at_constant_velocity() -> None:
    world = _empty_world()
    _set_agents(world, [[0.5, 0.5]], [[0.01, -0.02]])
    for _ in range(10):
        world.step(STOP)
    assert world.agent_xy_m[0] == pytest.approx([0.51, 0.48])


def test_continuous_collision_catches_pass_through() -> None:
    world = _empty_world()
    # 10 m/s for 0.1 s: from 0.5 m left of the robot to 0.5 m right of it, through it.
    _set_agents(world, [[-0.5, 0.0]], [[10.0, 0.0]])
    end_xy = world.agent_xy_m + world.scenario.dt_s * world.agent_vel_mps
    # Sampled at the ends of the step the agent never comes near the robot ...
    assert np.hypot(*(end_xy[0] - world.robot.position)) >= 10 * world.scenario.collision_distance_m
    # ... but it passes straight through it.
    assert world.step(STOP) == "collision"
    assert world.min_clearance_m == pytest.approx(-world.scenario.collision_distance_m)


@pytest.mark.parametrize(("agent_start_y_m", "expected"), [(-0.5, "collision"), (-0.25, "running")])
def test_collision_uses_synchronised_motion_of_both(agent_start_y_m: float, expected: str) -> None:
    # A fast holonomic robot goes (0, 0) -> (1, 0) in one step while an agent crosses its path
    # at x = 0.5 moving 1 m along +y. Both swept segments cross; they collide only if robot and
    # agent are at the crossing at the same time (start y -0.5), not a quarter step apart
    # (start y -0.25: closest approach 0.125 * sqrt(2)).
    world = _empty_world(robot_model="holonomic", v_max_mps=10.0, accel_max_mps2=100.0)
    _set_agents(world, [[0.5, agent_start_y_m]], [[0.0, 10.0]])
    assert world.step(VelocityCommand(0.0, -10.0)) == expected  # body -y is world +x (yaw pi/2)
    assert world.robot.x_m == pytest.approx(1.0)
    if expected == "running":
        assert world.min_clearance_m == pytest.approx(0.125 * math.sqrt(2) - 0.05)


def test_near_pass_is_not_a_collision_and_sets_min_clearance() -> None:
    world = _empty_world()
    _set_agents(world, [[-0.5, 0.08]], [[10.0, 0.0]])
    assert world.step(STOP) == "running"
    assert world.min_clearance_m == pytest.approx(0.08 - world.scenario.collision_distance_m)
    # Moving away does not raise the running minimum.
    assert world.clearance_m == pytest.approx(0.03)
    world.step(STOP)
    assert world.min_clearance_m == pytest.approx(0.03)
    # The clearance of the step alone grows as the agent goes.
    assert world.clearance_m == pytest.approx(math.hypot(0.5, 0.08) - 0.05)


def test_min_clearance_starts_at_initial_distance() -> None:
    sc = get_scenario("paper-50")
    world = CrowdWorld(sc, seed=4)
    dist = np.hypot(*(world.agent_xy_m - np.array(sc.start_xy_m)).T)
    assert world.min_clearance_m == pytest.approx(dist.min() - sc.collision_distance_m)
    assert world.min_clearance_m >= sc.spawn_clearance_start_m - sc.collision_distance_m


def test_min_clearance_is_running_minimum_over_steps() -> None:
    world = CrowdWorld(_no_collision(), seed=9)
    clearances = []
    for _ in range(300):
        before = world.agent_xy_m.copy()
        robot_before = world.robot.position
        world.step(FORWARD)
        # Closest approach during a step is at most the end-point distances.
        ends = min(
            np.hypot(*(before - robot_before).T).min(),
            np.hypot(*(world.agent_xy_m - world.robot.position).T).min(),
        )
        assert world.min_clearance_m <= ends + 1e-12
        clearances.append(world.min_clearance_m)
    assert np.all(np.diff(clearances) <= 0.0)


def test_episode_ends_at_collision() -> None:
    world = _empty_world()
    _set_agents(world, [[-0.5, 0.0]], [[10.0, 0.0]])
    world.step(STOP)
    with pytest.raises(RuntimeError):
        world.step(STOP)
    assert world.outcome == "collision"
    assert world.ground_truth()["id"][0] == 100


def test_success_when_driven_into_goal_box() -> None:
    sc = get_scenario("paper-20", n_agents=0, start_xy_m=(0.35, 0.8))
    world = CrowdWorld(sc, seed=0)
    outcome = "running"
    while outcome == "running":
        outcome = world.step(FORWARD)
    assert outcome == "success"
    assert sc.in_goal(world.robot.x_m, world.robot.y_m)
    assert world.robot.y_m < sc.goal_box_y_m[0] + 0.002  # reported on first entry
    with pytest.raises(RuntimeError):
        world.step(FORWARD)


def test_timeout_at_max_steps() -> None:
    world = CrowdWorld(get_scenario("paper-20", n_agents=0, max_steps=5), seed=0)
    assert [world.step(STOP) for _ in range(4)] == ["running"] * 4
    assert world.step(STOP) == "timeout"
    assert world.step_index == 5
    assert world.time_s == pytest.approx(0.5)
    with pytest.raises(RuntimeError):
        world.step(STOP)


def test_robot_follows_the_scenario_model() -> None:
    sc = get_scenario("paper-20", n_agents=0)
    world = CrowdWorld(sc, seed=0)
    expected = sc.make_robot_model().step(world.robot, FORWARD, sc.dt_s)
    world.step(FORWARD)
    assert world.odometry().x_m == pytest.approx(expected.x_m)
    assert world.odometry().y_m == pytest.approx(expected.y_m)
    assert world.odometry().stamp_s == world.time_s


def test_scan_sees_agent_in_range() -> None:
    world = _empty_world(range_noise_sigma_m=0.0)
    # Robot at the origin facing +y; an agent 0.15 ahead: the beam at robot angle 0 reads 0.1.
    _set_agents(world, [[0.0, 0.15]], [[0.005, 0.005]])
    scan = world.scan()
    assert scan.stamp_s == 0.0
    assert len(scan.ranges_m) == world.scenario.n_beams
    ahead = int(np.argmin(np.abs(scan.angles_rad)))
    assert scan.ranges_m[ahead] == pytest.approx(0.1)
    behind = int(np.argmin(np.abs(np.abs(scan.angles_rad) - math.pi)))
    assert np.isinf(scan.ranges_m[behind])


def test_ground_truth_table() -> None:
    world = CrowdWorld(get_scenario("paper-20"), seed=1)
    table = world.ground_truth()
    assert table.dtype == GROUND_TRUTH_DTYPE
    assert len(table) == 20
    np.testing.assert_array_equal(table["id"], world.agent_ids)
    np.testing.assert_array_equal(table["x"], world.agent_xy_m[:, 0])
    np.testing.assert_array_equal(table["vy"], world.agent_vel_mps[:, 1])
    assert (table["radius"] == 0.05).all()
