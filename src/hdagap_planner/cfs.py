"""Trajectory optimisation by the convex feasible set method, CFS (paper section 4).

Solve, for the waypoints ``x[1..N]`` with ``x[0]`` fixed,

    min_s  ||s - s_r||^2_Qr + ||s||^2_Qs
    s.t.   D(x[i], o_j[i]) >= d_safe[j, i]      for all steps i and agents j,
           |x[i] - x[i-1]| <= v_max * dt         (the robot's reach per step),

with ``Qr = 10 I + 10 A^T A`` and ``Qs = V^T V + 0.1 A^T A`` (``V``, ``A`` first and second
differences), the authors' weights. The distance constraints are non-convex; CFS replaces each by
the half plane tangent to its circle that contains the current iterate,
``n_ij . (x[i] - o_j[i]) >= d_safe[j, i]`` with ``n_ij`` the unit vector from ``o_j[i]`` to the
iterate's ``x[i]``, solves the resulting QP, and repeats from the solution.

Two choices of ours: the reach constraint is an octagon (four pairs of parallel half planes), and
each step's safety rows share one slack variable with a heavy penalty, so the QP is always
feasible and an unavoidable violation is minimised and reported rather than failing. Waypoints are
solved for in units of one step's reach relative to ``x[0]`` so that OSQP's tolerances mean the
same at any scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import osqp
import scipy.sparse as sp

from hdagap_msgs_py.types import FloatArray
from hdagap_msgs_py.validation import NON_NEGATIVE, POSITIVE, Bound, at_least, require

IntArray = npt.NDArray[np.intp]

_ACCEPTED = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)


@dataclass(frozen=True)
class CFSParams:
    """CFS parameters.

    Attributes:
        iterations: CFS iterations (linearise, solve); the paper uses one for real time.
        reach_m: maximum displacement per step (``v_max * dt``).
        reach_fraction: octagon half-width as a fraction of ``reach_m``.
        constraint_range_m: agents farther than ``d_safe`` plus this from an iterate's waypoint
            are left out of that step's constraints.
        slack_weight: quadratic penalty on the per-step slack, in the solver's units.
        slack_linear_weight: linear penalty on the per-step slack (an exact-penalty term).
        max_iter: OSQP's iteration limit per solve. A solve that stops short of a solution
            (any status but solved / solved inaccurate), raises, or returns non-finite values
            fails the optimisation: :attr:`CFSResult.solved` is ``False`` and the planner
            falls back to the DAGap reference trajectory (counted as ``cfs_failed``).
    """

    iterations: int = 1
    reach_m: float = 0.002
    reach_fraction: float = 0.95
    constraint_range_m: float = 0.1
    slack_weight: float = 1.0e2
    slack_linear_weight: float = 1.0e3
    max_iter: int = 4000

    def __post_init__(self) -> None:
        require(
            self,
            "CFS",
            iterations=at_least(1),
            reach_m=POSITIVE,
            reach_fraction=Bound("in (0, 1]", lambda v: 0 < v <= 1),
            constraint_range_m=NON_NEGATIVE,
            slack_weight=POSITIVE,
            slack_linear_weight=NON_NEGATIVE,
        )


@dataclass(frozen=True)
class CFSResult:
    """An optimised trajectory ``(N+1, 2)`` with its cost terms (metres, square metres)."""

    positions_m: FloatArray
    reference_cost: float
    smoothness_cost: float
    max_violation_m: float
    solved: bool


def _difference(n_points: int, order: int) -> sp.csr_matrix:
    d = sp.eye(n_points, format="csr")
    for _ in range(order):
        d = (d[1:] - d[:-1]).tocsr()
    return d


class CFSOptimizer:
    """CFS for a fixed horizon; the cost matrix is built once, constraints per call."""

    _DIRECTIONS = np.array([[math.cos(a), math.sin(a)] for a in np.arange(4) * math.pi / 4])

    def __init__(self, horizon_steps: int, params: CFSParams) -> None:
        self.horizon_steps = horizon_steps
        self.params = params
        n = horizon_steps + 1
        v, a = _difference(n, 1), _difference(n, 2)
        eye = sp.eye(n, format="csr")
        self._qr = (10.0 * eye + 10.0 * a.T @ a).tocsr()
        self._qs = (v.T @ v + 0.1 * a.T @ a).tocsr()
        h = (self._qr + self._qs)[1:, 1:]
        slack = sp.eye(horizon_steps) * (2.0 * params.slack_weight)
        self._p = sp.triu(sp.block_diag([2.0 * h, 2.0 * h, slack]), format="csc")
        # The rows that do not change between iterations (step reach, slack >= 0), as COO
        # triplets and bounds, so that each iteration builds its constraint matrix in one call.
        reach = self._reach_matrix()
        slack_rows = sp.hstack(
            [sp.csr_matrix((horizon_steps, 2 * horizon_steps)), sp.eye(horizon_steps)]
        )
        fixed = sp.vstack([reach, slack_rows]).tocoo()
        self._fixed_rows, self._fixed_cols, self._fixed_vals = fixed.row, fixed.col, fixed.data
        self._fixed_count = fixed.shape[0]
        bound = params.reach_fraction
        n_reach = reach.shape[0]
        self._fixed_lower = np.concatenate([np.full(n_reach, -bound), np.zeros(horizon_steps)])
        self._fixed_upper = np.concatenate(
            [np.full(n_reach, bound), np.full(horizon_steps, np.inf)]
        )

    def _reach_matrix(self) -> sp.csr_matrix:
        """Rows ``d_k . (z[i] - z[i-1])`` for the octagon's four directions, every step."""
        n = self.horizon_steps
        step_diff = _difference(n + 1, 1)[:, 1:]  # z[i] - z[i-1] with z[0] = 0
        rows = [
            sp.hstack([d[0] * step_diff, d[1] * step_diff, sp.csr_matrix((n, n))])
            for d in self._DIRECTIONS
        ]
        return sp.vstack(rows, format="csr")

    def cost_terms(self, positions_m: FloatArray, reference_m: FloatArray) -> tuple[float, float]:
        """``||s - s_r||^2_Qr`` and ``||s||^2_Qs`` of a trajectory (square metres).

        The smoothness term is taken relative to ``x[0]``, which leaves its difference terms
        unchanged and makes the cost independent of where the plan starts.
        """
        err = positions_m - reference_m
        rel = positions_m - positions_m[0]
        ref_cost = float(np.sum(err * (self._qr @ err)))
        smooth_cost = float(np.sum(rel * (self._qs @ rel)))
        return ref_cost, smooth_cost

    def optimize(
        self,
        reference_m: FloatArray,
        centers_xy_m: FloatArray,
        d_safe_m: FloatArray,
    ) -> CFSResult:
        """Optimise around the reference ``(N+1, 2)`` among agents ``(N+1, m, 2)``, ``(N+1, m)``."""
        n = self.horizon_steps
        scale = self.params.reach_m
        x0 = reference_m[0]
        ref = (reference_m - x0) / scale
        q_ref = np.asarray(self._qr @ ref)[1:]
        q = np.concatenate(
            [-2.0 * q_ref[:, 0], -2.0 * q_ref[:, 1], np.full(n, self.params.slack_linear_weight)]
        )
        iterate = reference_m.copy()
        solved = True
        for _ in range(self.params.iterations):
            (rows, cols, vals), lower = self._safety_rows(iterate, centers_xy_m, d_safe_m)
            m = len(lower)
            a_all = sp.csc_matrix(
                (
                    np.concatenate([vals, self._fixed_vals]),
                    (
                        np.concatenate([rows, m + self._fixed_rows]),
                        np.concatenate([cols, self._fixed_cols]),
                    ),
                ),
                shape=(m + self._fixed_count, 3 * n),
            )
            lo = np.concatenate([lower, self._fixed_lower])
            hi = np.concatenate([np.full(m, np.inf), self._fixed_upper])
            rel = (iterate[1:] - x0) / scale
            z = self._solve(q, a_all, lo, hi, np.concatenate([rel[:, 0], rel[:, 1], np.zeros(n)]))
            if z is None:
                solved = False
                break
            iterate = np.vstack([x0, x0 + scale * np.column_stack([z[:n], z[n : 2 * n]])])
        ref_cost, smooth_cost = self.cost_terms(iterate, reference_m)
        return CFSResult(
            positions_m=iterate,
            reference_cost=ref_cost,
            smoothness_cost=smooth_cost,
            max_violation_m=max_violation(iterate, centers_xy_m, d_safe_m),
            solved=solved,
        )

    def _solve(
        self, q: FloatArray, a: sp.csc_matrix, lo: FloatArray, hi: FloatArray, start: FloatArray
    ) -> FloatArray | None:
        """One QP solve from a warm start: the solution, or ``None`` if OSQP did not find one
        (including data it refuses: an infinite safe distance makes a lower bound of +inf)."""
        # Naming the algebra spares OSQP's default lookup, which tries to import its CUDA and
        # MKL backends at every construction (failed imports: about 0.6 ms a plan here).
        solver = osqp.OSQP(algebra="builtin")
        try:
            solver.setup(
                self._p,
                q,
                a,
                lo,
                hi,
                verbose=False,
                eps_abs=1e-5,
                eps_rel=1e-5,
                max_iter=self.params.max_iter,
                polishing=True,
            )
            solver.warm_start(x=start)
            res = solver.solve(raise_error=False)
        except osqp.OSQPException:
            return None
        if res.info.status_val not in _ACCEPTED or not np.all(np.isfinite(res.x)):
            return None
        return np.asarray(res.x)

    def _safety_rows(
        self, iterate: FloatArray, centers: FloatArray, d_safe: FloatArray
    ) -> tuple[tuple[IntArray, IntArray, FloatArray], FloatArray]:
        """Linearised distance constraints ``n . z[i] + slack[i] >= b`` around the iterate, as
        COO triplets ``(rows, cols, values)`` over ``(z_x, z_y, slack)`` and the bounds ``b``."""
        n = self.horizon_steps
        scale = self.params.reach_m
        x0 = iterate[0]
        rel = iterate[1:, None, :] - centers[1:]  # (N, m, 2)
        dist = np.hypot(rel[..., 0], rel[..., 1])
        radius = d_safe[1:]
        step, agent = np.nonzero(dist < radius + self.params.constraint_range_m)
        if len(step) == 0:
            empty = np.zeros(0, dtype=np.intp)
            return (empty, empty, np.zeros(0)), np.zeros(0)
        normal = rel[step, agent] / np.maximum(dist[step, agent], 1e-12)[:, None]
        # n . (x0 + scale z - o) >= r  <=>  n . z >= (r - n . (x0 - o)) / scale
        offset = np.einsum("kd,kd->k", normal, x0 - centers[1 + step, agent])
        lower = (radius[step, agent] - offset) / scale
        k = np.arange(len(step))
        rows = np.concatenate([k, k, k])
        cols = np.concatenate([step, n + step, 2 * n + step])
        vals = np.concatenate([normal[:, 0], normal[:, 1], np.ones(len(step))])
        return (rows, cols, vals), lower


def max_violation(positions_m: FloatArray, centers_xy_m: FloatArray, d_safe_m: FloatArray) -> float:
    """Largest shortfall of ``D(x[i], o_j[i])`` below ``d_safe[j, i]`` over steps 1..N.

    Returns 0 when every step is safe.
    """
    if centers_xy_m.shape[1] == 0:
        return 0.0
    rel = positions_m[1:, None, :] - centers_xy_m[1:]
    shortfall = d_safe_m[1:] - np.hypot(rel[..., 0], rel[..., 1])
    return float(max(0.0, shortfall.max()))
