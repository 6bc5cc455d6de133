"""CFS trajectory optimisation: constraints hold, reach is respected, free references are kept."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hdagap_bringup.stack import PlanningCore
from hdagap_msgs_py.types import RobotState, SafeDistances, empty_tracks
from hdagap_planner.cfs import CFSOptimizer, CFSParams, max_violation
from hdagap_planner.planner import PlannerParams
from hdagap_planner.schedule import ScheduleParams

N = 30
REACH = 0.002


def _straight(direction: np.ndarray, step: float = 0.0019) -> np.ndarray:
    return step * np.arange(N + 1)[:, None] * direction


def _differences(n: int, order: int) -> np.ndarray:
    return np.diff(np.eye(n), n=order, axis=0)


def test_no_agents_gives_the_closed_form_optimum():
    opt = CFSOptimizer(N, CFSParams(reach_m=REACH))
    ref = _straight(np.array([0.6, 0.8]))
    res = opt.optimize(ref, np.zeros((N + 1, 0, 2)), np.zeros((N + 1, 0)))
    assert res.solved
    # min ||s - s_r||^2_Qr + ||s||^2_Qs with x[0] fixed: (Qr + Qs)[1:, 1:] s = (Qr s_r)[1:].
    v, a = _differences(N + 1, 1), _differences(N + 1, 2)
    qr = 10 * np.eye(N + 1) + 10 * a.T @ a
    qs = v.T @ v + 0.1 * a.T @ a
    expected = np.linalg.solve((qr + qs)[1:, 1:], (qr @ ref)[1:])
    np.testing.assert_allclose(res.positions_m[1:], expected, atol=1e-6)
    # The velocity penalty shortens the path a little, so it stays near the reference.
    assert np.abs(res.positions_m - ref).max() < 2e-4
    assert res.max_violation_m == 0.0


@pytest.mark.parametrize("iterations", [1, 3])
def test_static_agent_on_the_path_is_avoided(iterations):
    # The reference runs straight through an agent 3 cm ahead, slightly off-centre.
    ref = _straight(np.array([0.0, 1.0]))
    centers = np.broadcast_to(np.array([0.004, 0.04]), (N + 1, 1, 2)).copy()
    d_safe = np.full((N + 1, 1), 0.02)
    assert max_violation(ref, centers, d_safe) > 0.015
    res = CFSOptimizer(N, CFSParams(reach_m=REACH, iterations=iterations)).optimize(
        ref, centers, d_safe
    )
    assert res.solved
    assert res.max_violation_m < 1e-4
    steps = np.hypot(*np.diff(res.positions_m, axis=0).T)
    assert np.all(steps <= REACH / np.cos(np.pi / 8) + 1e-6)
    np.testing.assert_array_equal(res.positions_m[0], ref[0])
    # It passes on the side away from the offset agent.
    assert res.positions_m[20, 0] < 0


def test_moving_agent_constraints_hold_per_step():
    ref = _straight(np.array([1.0, 0.0]))
    # An agent crossing the path from below, predicted over the horizon.
    t = 0.1 * np.arange(N + 1)
    centers = np.stack([np.full(N + 1, 0.03), -0.03 + 0.02 * t], axis=-1)[:, None, :]
    d_safe = np.linspace(0.01, 0.02, N + 1)[:, None]
    res = CFSOptimizer(N, CFSParams(reach_m=REACH, iterations=2)).optimize(ref, centers, d_safe)
    dist = np.hypot(*(res.positions_m[1:] - centers[1:, 0]).T)
    assert np.all(dist >= d_safe[1:, 0] - 1e-4)


def test_unavoidable_violation_is_minimised_not_failed():
    # Start inside an agent's safe circle: the early steps cannot be satisfied.
    ref = _straight(np.array([1.0, 0.0]))
    centers = np.zeros((N + 1, 1, 2))
    d_safe = np.full((N + 1, 1), 0.05)
    res = CFSOptimizer(N, CFSParams(reach_m=REACH)).optimize(ref, centers, d_safe)
    assert res.solved
    assert res.max_violation_m > 0
    # It moves away from the agent as fast as it can.
    assert np.hypot(*res.positions_m[-1]) > 0.9 * N * REACH * 0.95


def test_cost_terms_match_their_definition():
    opt = CFSOptimizer(N, CFSParams(reach_m=REACH))
    ref = _straight(np.array([1.0, 0.0]))
    traj = ref + 0.001 * np.sin(np.arange(N + 1))[:, None]
    traj[0] = ref[0]
    ref_cost, smooth_cost = opt.cost_terms(traj, ref)
    err = traj - ref
    acc = np.diff(err, n=2, axis=0)
    assert ref_cost == pytest.approx(10 * np.sum(err**2) + 10 * np.sum(acc**2))
    vel, acc_t = np.diff(traj, axis=0), np.diff(traj, n=2, axis=0)
    assert smooth_cost == pytest.approx(np.sum(vel**2) + 0.1 * np.sum(acc_t**2))


def _blocked_case() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A straight reference through a static agent 3 cm ahead."""
    ref = _straight(np.array([1.0, 0.0]))
    centers = np.tile(np.array([[0.03, 0.001]]), (N + 1, 1, 1))
    return ref, centers, np.full((N + 1, 1), 0.02)


@pytest.mark.parametrize("d_safe_m", [None, np.inf])
def test_failed_solve_is_reported_and_keeps_the_reference(d_safe_m):
    ref, centers, d_safe = _blocked_case()
    if d_safe_m is None:
        # One OSQP iteration cannot solve the problem: status "maximum iterations reached".
        params = CFSParams(reach_m=REACH, max_iter=1)
    else:
        # An infinite safe distance is a lower bound of +inf, which OSQP refuses at setup.
        params, d_safe = CFSParams(reach_m=REACH), np.full_like(d_safe, d_safe_m)
    res = CFSOptimizer(N, params).optimize(ref, centers, d_safe)
    assert not res.solved
    np.testing.assert_array_equal(res.positions_m, ref)
    assert CFSOptimizer(N, CFSParams(reach_m=REACH)).optimize(*_blocked_case()).solved


def test_planner_falls_back_to_the_reference_and_counts_cfs_failed():
    tracks = empty_tracks(2)
    tracks["x"], tracks["y"] = [0.0, 0.05], [0.06, 0.07]
    safe = SafeDistances(0.0, 0.1, tracks["id"], np.full((2, N + 6), 0.03), N)
    base = PlannerParams()
    failing = replace(base, cfs=replace(base.cfs, max_iter=1))
    core = PlanningCore(failing, ScheduleParams(latency_steps=0), goal_xy_m=(0.0, 1.0))
    result = core.step(0.0, RobotState(0.0, 0.0, 0.0, 0.0, 0.0), tracks, safe)
    assert result is not None and result.cfs_failed
    np.testing.assert_array_equal(result.chosen, result.reference)
    assert core.counters.values["cfs_failed"] == 1
    good = PlanningCore(base, ScheduleParams(latency_steps=0), goal_xy_m=(0.0, 1.0))
    ok = good.step(0.0, RobotState(0.0, 0.0, 0.0, 0.0, 0.0), tracks, safe)
    assert ok is not None and not ok.cfs_failed
    assert "cfs_failed" not in good.counters.values
