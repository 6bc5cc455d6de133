"""The exact 2-D QP against general-purpose solvers on random problems."""

from __future__ import annotations

import numpy as np
import osqp
import pytest
from scipy import sparse
from scipy.optimize import linprog

from hdagap_safety.qp2d import min_max_violation, solve_box_qp_2d


def _osqp_solve(
    u_ref: np.ndarray,
    weights: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    g: np.ndarray,
    h: np.ndarray,
) -> np.ndarray:
    solver = osqp.OSQP()
    a = sparse.csc_matrix(np.vstack([g, np.eye(2)]))
    solver.setup(
        P=sparse.csc_matrix(np.diag(weights)),
        q=-weights * u_ref,
        A=a,
        l=np.concatenate([np.full(len(h), -np.inf), lo]),
        u=np.concatenate([h, hi]),
        eps_abs=1e-10,
        eps_rel=1e-10,
        max_iter=200000,
        polishing=True,
        verbose=False,
    )
    return solver.solve(raise_error=False).x


def _random_problem(rng: np.random.Generator, m: int) -> tuple[np.ndarray, ...]:
    weights = rng.uniform(0.1, 10.0, 2)
    lo = rng.uniform(-2.0, 0.0, 2)
    hi = lo + rng.uniform(0.1, 3.0, 2)
    u_ref = rng.uniform(-3.0, 3.0, 2)
    g = rng.normal(size=(m, 2))
    # Offsets around a random interior point keep a good share of the problems feasible.
    anchor = rng.uniform(lo, hi)
    h = g @ anchor + rng.uniform(-0.5, 1.0, m)
    return u_ref, weights, lo, hi, g, h


def test_feasible_problems_match_osqp() -> None:
    rng = np.random.default_rng(1)
    compared = 0
    for _ in range(300):
        u_ref, weights, lo, hi, g, h = _random_problem(rng, int(rng.integers(1, 8)))
        sol = solve_box_qp_2d(u_ref, weights, lo, hi, g, h)
        if not sol.feasible:
            continue
        assert np.all(g @ sol.u <= h + 1e-9)
        assert np.all((sol.u >= lo) & (sol.u <= hi))
        expected = _osqp_solve(u_ref, weights, lo, hi, g, h)
        osqp_feasible = np.max(g @ expected - h) <= 1e-9 and np.all(
            (expected >= lo - 1e-9) & (expected <= hi + 1e-9)
        )
        if not osqp_feasible:
            continue  # OSQP did not converge on this one: it is the reference, not the subject
        compared += 1
        np.testing.assert_allclose(sol.u, expected, atol=1e-6)
    assert compared > 100


def test_infeasible_problems_minimise_the_largest_violation() -> None:
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(300):
        u_ref, weights, lo, hi, g, h = _random_problem(rng, int(rng.integers(2, 8)))
        sol = solve_box_qp_2d(u_ref, weights, lo, hi, g, h)
        if sol.feasible:
            continue
        checked += 1
        # LP in (u, t): min t  s.t.  g u - t <= h, lo <= u <= hi.
        lp = linprog(
            c=[0.0, 0.0, 1.0],
            A_ub=np.column_stack([g, -np.ones(len(h))]),
            b_ub=h,
            bounds=[(lo[0], hi[0]), (lo[1], hi[1]), (None, None)],
        )
        assert lp.status == 0
        assert sol.max_violation == pytest.approx(lp.fun, abs=1e-8)
        assert np.max(g @ sol.u - h) <= lp.fun + 1e-8
        assert np.all((sol.u >= lo) & (sol.u <= hi))
    assert checked > 50


def test_infeasible_choice_among_minimisers_is_nearest_to_reference() -> None:
    # Two contradicting constraints on u[0] only; u[1] is free, so it must stay at its reference.
    g = np.array([[1.0, 0.0], [-1.0, 0.0]])
    h = np.array([-1.0, -1.0])
    sol = solve_box_qp_2d(
        np.array([0.7, 0.3]), np.ones(2), np.array([-2.0, -2.0]), np.array([2.0, 2.0]), g, h
    )
    assert not sol.feasible
    assert sol.max_violation == pytest.approx(1.0)
    np.testing.assert_allclose(sol.u, [0.0, 0.3], atol=1e-8)


def test_uncontrollable_row_is_reported_but_does_not_loosen_others() -> None:
    g = np.array([[0.0, 0.0], [1.0, 0.0]])
    h = np.array([-5.0, 0.5])
    sol = solve_box_qp_2d(
        np.array([1.0, 1.0]), np.ones(2), np.array([-2.0, -2.0]), np.array([2.0, 2.0]), g, h
    )
    assert not sol.feasible
    assert sol.max_violation == pytest.approx(5.0)
    np.testing.assert_allclose(sol.u, [0.5, 1.0], atol=1e-9)


def test_min_max_violation_single_row_is_a_corner() -> None:
    z, worst = min_max_violation(
        np.array([[1.0, 2.0]]), np.array([0.0]), np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    )
    np.testing.assert_allclose(z, [-1.0, -1.0])
    assert worst == pytest.approx(-3.0)
