"""Safety index, its derivative, and the SSA filter's guarantees (paper section 6)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog

from hdagap_msgs_py.kinematics import RobotModel, rotation_matrix
from hdagap_msgs_py.types import Plan, RobotState
from hdagap_safety.reference import ReferenceController
from hdagap_safety.ssa import (
    SSAFilter,
    SSAParams,
    safety_index,
    safety_index_lie_derivatives,
)
from hdagap_sim.scenarios import get_scenario

DT_S = 0.1
COLLISION_DISTANCE_M = 0.05
PHI_GROWTH_TOL = 2e-5
"""Allowed growth of an active safety index per 0.1 s step (0.2 % of d_min^2): the constraint is
imposed in continuous time, the robot moves in 0.1 s steps."""

UNICYCLE = get_scenario("paper-20").make_robot_model()
HOLONOMIC = get_scenario("paper-50-holonomic").make_robot_model()
MODELS = pytest.mark.parametrize("model", [UNICYCLE, HOLONOMIC], ids=lambda m: m.name)


def _phi(state: RobotState, agent_xy: np.ndarray, agent_vel: np.ndarray) -> float:
    p = SSAParams()
    rel_pos = (state.position - agent_xy)[None]
    rel_vel = (state.velocity - agent_vel)[None]
    return float(safety_index(rel_pos, rel_vel, p.d_min_m, p.k)[0])


def _random_state(model: RobotModel, rng: np.random.Generator) -> RobotState:
    yaw = rng.uniform(-math.pi, math.pi)
    v_max = model.limits.v_max_mps
    if model.name == "unicycle":
        speed = rng.uniform(0.0, v_max)
        return RobotState(0.0, 0.0, yaw, speed * math.cos(yaw), speed * math.sin(yaw))
    # Inside the holonomic limits, which hold per axis of base_link; the state is in odom.
    vx, vy = rotation_matrix(yaw) @ rng.uniform(-v_max, v_max, 2)
    return RobotState(0.0, 0.0, yaw, float(vx), float(vy))


def test_safety_index_by_hand() -> None:
    rel_pos = np.array([[0.1, 0.0], [0.3, 0.4], [0.0, 0.05]])
    rel_vel = np.array([[-0.02, 0.0], [0.0, 0.1], [0.0, 0.0]])
    phi = safety_index(rel_pos, rel_vel, d_min=0.1, k=0.1)
    # d = 0.1 closing at 0.02: 0.01 - 0.01 + 0.002; d = 0.5 opening at 0.08: 0.01 - 0.25 - 0.008;
    # at rest at d = 0.05: 0.01 - 0.0025.
    np.testing.assert_allclose(phi, [0.002, -0.248, 0.0075])


@MODELS
def test_phi_dot_matches_finite_difference_of_a_simulated_step(model: RobotModel) -> None:
    rng = np.random.default_rng(3)
    dt_s = 1e-6  # the finite difference is first order: O(dt) error relative to phi_ddot
    k = SSAParams().k
    for _ in range(50):
        state = _random_state(model, rng)
        agent_xy = rng.uniform(-0.2, 0.2, 2)
        agent_vel = rng.uniform(-0.02, 0.02, 2)
        lo, hi = model.control_bounds(state, dt_s)
        u = rng.uniform(np.maximum(lo, -1.0), np.minimum(hi, 1.0))
        lf, lg = safety_index_lie_derivatives(
            (state.position - agent_xy)[None],
            (state.velocity - agent_vel)[None],
            model.control_matrix(state),
            k,
        )
        predicted = float(lf[0] + lg[0] @ u)
        nxt = model.step(state, model.command_from_control(state, u, dt_s), dt_s)
        measured = (
            _phi(nxt, agent_xy + agent_vel * dt_s, agent_vel) - _phi(state, agent_xy, agent_vel)
        ) / dt_s
        assert measured == pytest.approx(predicted, rel=1e-4, abs=1e-8)


@MODELS
def test_no_agents_returns_clipped_reference(model: RobotModel) -> None:
    ssa = SSAFilter(model)
    state = RobotState(0.0, 0.0, 0.3, 0.01 * math.cos(0.3), 0.01 * math.sin(0.3))
    u_ref = np.array([5.0, -7.0])
    lo, hi = model.control_bounds(state, DT_S)
    u, info = ssa.filter(state, u_ref, np.zeros((0, 2)), np.zeros((0, 2)), DT_S)
    np.testing.assert_array_equal(u, np.clip(u_ref, lo, hi))
    assert not info.modified and not info.infeasible and info.n_active == 0


@MODELS
def test_distant_agents_leave_reference_unchanged(model: RobotModel) -> None:
    ssa = SSAFilter(model)
    state = RobotState(0.0, 0.0, 0.0, 0.01, 0.0)
    u_ref = np.array([0.05, 0.0])
    u, info = ssa.filter(state, u_ref, np.array([[0.5, 0.0]]), np.array([[-0.02, 0.0]]), DT_S)
    np.testing.assert_array_equal(u, u_ref)
    assert info.max_phi < 0 and info.n_active == 0 and not info.modified


@MODELS
def test_output_always_inside_control_bounds(model: RobotModel) -> None:
    rng = np.random.default_rng(4)
    ssa = SSAFilter(model)
    n_modified = 0
    for _ in range(300):
        state = _random_state(model, rng)
        m = int(rng.integers(0, 8))
        agents_xy = rng.uniform(-0.15, 0.15, (m, 2))
        agents_vel = rng.uniform(-0.02, 0.02, (m, 2))
        u_ref = rng.uniform(-3.0, 3.0, 2)
        u, info = ssa.filter(state, u_ref, agents_xy, agents_vel, DT_S)
        lo, hi = model.control_bounds(state, DT_S)
        assert np.all((u >= lo) & (u <= hi))
        n_modified += info.modified
    assert n_modified > 30


def _simulate_encounter(
    model: RobotModel,
    agent_xy: np.ndarray,
    agent_vel: np.ndarray,
    steps: int = 600,
    yaw_rad: float = math.pi / 2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Robot at the origin, yawed ``yaw_rad``, tracks a plan straight north at full speed past
    one agent.

    Returns per step the safety index and distance after the step, whether the SSA reported
    the step infeasible, and how many steps it modified the reference.
    """
    reference = ReferenceController(model)
    ssa = SSAFilter(model)
    north_m = model.limits.v_max_mps * DT_S * np.arange(steps + 1)
    plan = Plan(0.0, DT_S, np.column_stack([np.zeros(steps + 1), north_m]))
    state = RobotState(0.0, 0.0, yaw_rad, 0.0, 0.0)
    phis, distances, infeasible, n_modified = [], [], [], 0
    for i in range(steps):
        u_ref = reference.control(state, plan, i * DT_S, DT_S)
        u, info = ssa.filter(state, u_ref, agent_xy[None], agent_vel[None], DT_S)
        n_modified += info.modified
        infeasible.append(info.infeasible)
        state = model.step(state, model.command_from_control(state, u, DT_S), DT_S)
        agent_xy = agent_xy + agent_vel * DT_S
        phis.append(_phi(state, agent_xy, agent_vel))
        distances.append(float(np.hypot(*(state.position - agent_xy))))
    return np.array(phis), np.array(distances), np.array(infeasible), n_modified


def _assert_safe(
    phis: np.ndarray, distances: np.ndarray, checked: np.ndarray | None = None
) -> None:
    """No collision, and an active safety index never grows (on the ``checked`` steps)."""
    assert distances.min() >= COLLISION_DISTANCE_M
    # phis[i] is after step i, so step i + 1 starts from it.
    active = phis[:-1] >= 0.0
    assert active.any(), "the encounter never activated the SSA"
    if checked is not None:
        active &= checked[1:]
    assert np.max(np.diff(phis)[active]) <= PHI_GROWTH_TOL


@pytest.mark.parametrize("lateral_offset_m", [0.0, 0.01, 0.03])
@pytest.mark.parametrize("agent_speed_mps", [0.005, 0.02])
# Facing the way it drives, and yawed off it: the control is in base_link, B = R(yaw).
@pytest.mark.parametrize("yaw_rad", [math.pi / 2, math.pi / 4, -2.5])
def test_head_on_encounter_holonomic(
    lateral_offset_m: float, agent_speed_mps: float, yaw_rad: float
) -> None:
    phis, distances, _, n_modified = _simulate_encounter(
        HOLONOMIC,
        np.array([lateral_offset_m, 0.5]),
        np.array([0.0, -agent_speed_mps]),
        yaw_rad=yaw_rad,
    )
    _assert_safe(phis, distances)
    assert n_modified > 0


def test_head_on_encounter_holonomic_diagonal_agent() -> None:
    # The paper's fastest agents move at 0.02 m/s per component, 0.028 m/s overall.
    phis, distances, _, _ = _simulate_encounter(
        HOLONOMIC, np.array([0.3, 0.6]), np.array([-0.02, -0.02])
    )
    _assert_safe(phis, distances)


@MODELS
def test_driving_at_a_standing_agent_stops_short(model: RobotModel) -> None:
    phis, distances, _, _ = _simulate_encounter(model, np.array([0.0, 0.3]), np.zeros(2))
    _assert_safe(phis, distances)
    assert np.all(np.abs(np.diff(distances[-10:])) < 1e-9), "the robot should end at rest"
    assert distances[-1] >= 0.09


def test_unicycle_crossing_agent() -> None:
    # The agent crosses the robot's path from the left. The unicycle brakes; at rest it cannot
    # move away from an agent passing in front (it can only drive forward), so the SSA reports
    # those steps infeasible while the agent passes; it must still not collide, and phi must not
    # grow on any step the SSA called feasible.
    phis, distances, infeasible, n_modified = _simulate_encounter(
        UNICYCLE, np.array([-0.3, 0.3]), np.array([0.02, 0.0])
    )
    _assert_safe(phis, distances, checked=~infeasible)
    assert infeasible.any() and n_modified > 0


def test_unicycle_at_rest_uses_acceleration_row() -> None:
    # At v = 0 the yaw rate does not move the robot point (B has a zero column); the forward
    # acceleration still works: an agent closing in from behind makes the robot drive off.
    ssa = SSAFilter(UNICYCLE)
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.0)
    u_ref = np.array([0.0, 0.5])
    u, info = ssa.filter(state, u_ref, np.array([[0.0, -0.09]]), np.array([[0.0, 0.02]]), DT_S)
    assert info.n_active == 1 and info.modified
    assert u[0] > 0.0
    assert u[1] == pytest.approx(0.5)


def test_unicycle_at_rest_with_agent_ahead_stays_put() -> None:
    ssa = SSAFilter(UNICYCLE)
    state = RobotState(0.0, 0.0, math.pi / 2, 0.0, 0.0)
    u, info = ssa.filter(
        state, np.array([0.1, 0.0]), np.array([[0.0, 0.09]]), np.array([[0.0, -0.02]]), DT_S
    )
    assert info.infeasible
    assert u[0] == pytest.approx(0.0, abs=1e-9)


@MODELS
def test_converging_agents_are_infeasible_with_minimal_max_violation(model: RobotModel) -> None:
    ssa = SSAFilter(model)
    k, eta = ssa.params.k, ssa.params.eta
    state = RobotState(0.0, 0.0, 0.4, 0.01 * math.cos(0.4), 0.01 * math.sin(0.4))
    angles = np.deg2rad([0.0, 90.0, 180.0, 270.0]) + 0.2
    directions = np.column_stack([np.cos(angles), np.sin(angles)])
    agents_xy = 0.08 * directions
    agents_vel = -0.02 * directions
    u_ref = np.array([0.05, 0.3])
    u, info = ssa.filter(state, u_ref, agents_xy, agents_vel, DT_S)
    lo, hi = model.control_bounds(state, DT_S)

    assert info.infeasible and info.n_active == 4
    assert np.all((u >= lo) & (u <= hi))
    rel_pos, rel_vel = state.position - agents_xy, state.velocity - agents_vel
    lf, lg = safety_index_lie_derivatives(rel_pos, rel_vel, model.control_matrix(state), k)
    h = -eta * safety_index(rel_pos, rel_vel, ssa.params.d_min_m, k) - lf
    lp = linprog(
        c=[0.0, 0.0, 1.0],
        A_ub=np.column_stack([lg, -np.ones(4)]),
        b_ub=h,
        bounds=[(lo[0], hi[0]), (lo[1], hi[1]), (None, None)],
    )
    assert lp.status == 0 and lp.fun > 0
    assert np.max(lg @ u - h) == pytest.approx(lp.fun, rel=1e-6)
    assert info.max_violation == pytest.approx(lp.fun, rel=1e-6)


def test_default_weights_normalise_by_control_limits() -> None:
    lim = UNICYCLE.limits
    ssa = SSAFilter(UNICYCLE)
    np.testing.assert_allclose(
        ssa.weights, [1 / lim.accel_max_mps2**2, 1 / lim.yaw_rate_max_radps**2]
    )
    assert SSAFilter(UNICYCLE, SSAParams(control_weights=(1.0, 2.0))).weights.tolist() == [1, 2]
    with pytest.raises(ValueError, match="invalid SSA"):
        SSAParams(eta=0.0)
