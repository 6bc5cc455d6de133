"""Exact solver for the SSA's two-variable quadratic programme.

The safety filter (paper section 6) solves, every control step,

    min_u (u - u_ref)^T W (u - u_ref)   s.t.   lo <= u <= hi,   G u <= h,

with ``u`` two-dimensional, ``W`` diagonal and one row of ``G`` per agent whose safety index is
non-negative. With ``z = W^(1/2) u`` the cost is the squared Euclidean distance to
``z_ref = W^(1/2) u_ref``, so the optimum is the projection of ``z_ref`` onto a convex polygon.
That projection is either ``z_ref`` itself, the foot of the perpendicular on one edge line, or a
vertex (the intersection of two edge lines); enumerating these candidates, keeping the feasible
ones and taking the nearest is exact, has no iteration limit or solver tolerance to tune, and with
the handful of constraints the SSA produces is faster than calling a general QP solver from Python.

When the polygon is empty (converging agents, the paper's trap) the problem has no solution. The
defined behaviour is then to minimise the largest violation ``max_j (G_j u - h_j)`` over the box
(a linear programme in ``(u, t)`` whose optimum lies at a vertex, again enumerated exactly) and,
among the controls that attain that minimum, to return the one nearest to ``u_ref``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from itertools import combinations

import numpy as np
import numpy.typing as npt

from hdagap_msgs_py.types import FloatArray

IntArray = npt.NDArray[np.intp]

FEASIBILITY_TOL = 1e-9
"""Allowed constraint slack, in normalised control units (rows are unit-norm in ``z`` space)."""

_PARALLEL_TOL = 1e-12
"""Below this |determinant| two unit-norm lines are treated as parallel (no vertex)."""

_ZERO_ROW_NORM = 1e-15
"""A constraint row this small is not affected by the control (e.g. the unicycle at rest)."""


@dataclass(frozen=True)
class QPSolution:
    """Result of :func:`solve_box_qp_2d`.

    Attributes:
        u: the minimiser, always inside the box.
        feasible: whether every constraint ``G u <= h`` could be met.
        max_violation: ``max_j (G_j u - h_j)`` clipped at 0, in the units of ``h``; 0 when feasible.
    """

    u: FloatArray
    feasible: bool
    max_violation: float


@cache
def _pairs(n: int) -> tuple[IntArray, IntArray]:
    i, j = np.triu_indices(n, 1)
    return i, j


@cache
def _triples(n: int) -> IntArray:
    return np.array(list(combinations(range(n), 3)), dtype=np.intp).reshape(-1, 3)


_BOX_NORMALS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


def _box_offsets(lo: FloatArray, hi: FloatArray) -> FloatArray:
    return np.array([hi[0], -lo[0], hi[1], -lo[1]])


def project_onto_polygon(z_ref: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray | None:
    """Euclidean projection of ``z_ref`` onto the bounded polygon ``{z : a z <= b}``.

    Candidates are tried from the cheapest: ``z_ref``; the feet of the perpendiculars on the lines
    ``z_ref`` violates (a feasible foot is the projection, because the polygon lies inside that
    half-plane); the vertices. At an optimal vertex ``z_ref - z* = l_i a_i + l_j a_j`` with
    ``l >= 0`` not both zero, so ``l_i s_i + l_j s_j = |z_ref - z*|^2 > 0`` for the slacks ``s``:
    one of its two lines is violated, and only such pairs need intersecting.

    Args:
        z_ref: point to project, shape (2,).
        a: constraint normals, shape (n, 2), each of unit norm.
        b: offsets, shape (n,).

    Returns:
        The nearest feasible point, or ``None`` when no candidate is feasible (empty polygon).
    """
    slack = a @ z_ref - b
    violated = slack > FEASIBILITY_TOL
    if not violated.any():
        return z_ref.copy()
    a_v, b_v = a[violated], b[violated]
    feet = z_ref - slack[violated, None] * a_v
    feasible = ((feet @ a.T - b) <= FEASIBILITY_TOL).all(axis=1)
    if feasible.any():
        return feet[int(feasible.argmax())]
    # Vertices of each violated line with every line, by Cramer's rule (self-pairs have det 0).
    det = a_v[:, :1] * a[:, 1] - a_v[:, 1:] * a[:, 0]
    ok = np.abs(det) > _PARALLEL_TOL
    iv, j = np.nonzero(ok)
    det = det[ok]
    vertices = np.empty((len(det), 2))
    vertices[:, 0] = (b_v[iv] * a[j, 1] - b[j] * a_v[iv, 1]) / det
    vertices[:, 1] = (a_v[iv, 0] * b[j] - a[j, 0] * b_v[iv]) / det
    feasible = ((vertices @ a.T - b) <= FEASIBILITY_TOL).all(axis=1)
    if not feasible.any():
        return None
    vertices = vertices[feasible]
    return vertices[int(((vertices - z_ref) ** 2).sum(axis=1).argmin())]


def min_max_violation(
    g: FloatArray, h: FloatArray, lo: FloatArray, hi: FloatArray
) -> tuple[FloatArray, float]:
    """Minimise ``f(z) = max_j (g_j z - h_j)`` over the box ``lo <= z <= hi`` exactly.

    The epigraph LP ``min t  s.t.  g z - h <= t, box`` has its optimum at a vertex where three of
    its constraints are tight: two box bounds (a corner), one box bound and two rows of equal
    violation (a point on an edge), or three rows of equal violation (an interior point). All of
    them are enumerated and the best one inside the box is returned.

    Args:
        g: constraint rows, shape (m, 2), m >= 1.
        h: offsets, shape (m,).
        lo: lower box corner, shape (2,).
        hi: upper box corner, shape (2,).

    Returns:
        ``(z, f(z))`` at a minimiser.
    """
    parts = [np.array([[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]])]
    m = len(h)
    if m >= 2:
        i, j = _pairs(m)
        dg, dh = g[i] - g[j], h[i] - h[j]
        for fixed in (0, 1):
            free = 1 - fixed
            ok = np.abs(dg[:, free]) > _PARALLEL_TOL
            dg_ok, dh_ok = dg[ok], dh[ok]
            for value in (lo[fixed], hi[fixed]):
                points = np.empty((len(dh_ok), 2))
                points[:, fixed] = value
                points[:, free] = (dh_ok - dg_ok[:, fixed] * value) / dg_ok[:, free]
                parts.append(points)
    if m >= 3:
        t = _triples(m)
        d1, d2 = g[t[:, 0]] - g[t[:, 1]], g[t[:, 0]] - g[t[:, 2]]
        e1, e2 = h[t[:, 0]] - h[t[:, 1]], h[t[:, 0]] - h[t[:, 2]]
        det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        ok = np.abs(det) > _PARALLEL_TOL
        det, d1, d2, e1, e2 = det[ok], d1[ok], d2[ok], e1[ok], e2[ok]
        points = np.empty((len(det), 2))
        points[:, 0] = (e1 * d2[:, 1] - e2 * d1[:, 1]) / det
        points[:, 1] = (d1[:, 0] * e2 - d2[:, 0] * e1) / det
        parts.append(points)
    candidates = np.concatenate(parts)
    margin = FEASIBILITY_TOL * np.maximum(hi - lo, 1.0)
    inside = ((candidates >= lo - margin) & (candidates <= hi + margin)).all(axis=1)
    candidates = np.clip(candidates[inside], lo, hi)
    worst = (candidates @ g.T - h).max(axis=1)
    best = int(worst.argmin())
    return candidates[best], float(worst[best])


def solve_box_qp_2d(
    u_ref: FloatArray,
    weights: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    g: FloatArray,
    h: FloatArray,
) -> QPSolution:
    """Solve ``min (u - u_ref)^T diag(weights) (u - u_ref)  s.t.  lo <= u <= hi, g u <= h``.

    Infeasible constraints are handled as described in the module docstring. Rows of ``g`` that
    the control cannot affect (all zero) take no part in the optimisation: they are met or not
    whatever ``u`` is, so they only count towards ``feasible`` and ``max_violation``; letting them
    set the minimax level would needlessly loosen every other constraint to their violation.

    Args:
        u_ref: reference control, shape (2,).
        weights: positive diagonal of ``W``, shape (2,).
        lo: lower control bounds, shape (2,).
        hi: upper control bounds, shape (2,), ``hi >= lo``.
        g: constraint rows, shape (m, 2); m may be 0.
        h: constraint offsets, shape (m,).

    Returns:
        The solution; ``u`` is always within ``[lo, hi]``.
    """
    scale = np.sqrt(weights)
    z_lo, z_hi = lo * scale, hi * scale
    z_ref = u_ref * scale
    g_z = g / scale
    norms = np.sqrt((g_z**2).sum(axis=1))
    controllable = norms > _ZERO_ROW_NORM
    fixed_violation = float(np.max(-h[~controllable], initial=0.0))
    g_c, h_c, n_c = g_z[controllable], h[controllable], norms[controllable]
    normals = np.concatenate([g_c / n_c[:, None], _BOX_NORMALS])
    box_b = _box_offsets(z_lo, z_hi)

    z = project_onto_polygon(z_ref, normals, np.concatenate([h_c / n_c, box_b]))
    violation = 0.0
    if z is None:
        z_minimax, violation = min_max_violation(g_c, h_c, z_lo, z_hi)
        # A polygon that is empty only by round-off (a degenerate point or sliver) is feasible.
        round_off = FEASIBILITY_TOL * float(np.max(np.abs(h_c)))
        if violation <= round_off:
            violation = 0.0
        # Relax every row by the least achievable violation (plus round-off) and take the point
        # of that level set nearest the reference; the minimiser itself is always such a point.
        relax = violation + round_off
        relaxed = project_onto_polygon(z_ref, normals, np.concatenate([(h_c + relax) / n_c, box_b]))
        z = relaxed if relaxed is not None else z_minimax
    u = np.clip(z / scale, lo, hi)
    max_violation = max(violation, fixed_violation)
    return QPSolution(u, feasible=max_violation == 0.0, max_violation=max_violation)
