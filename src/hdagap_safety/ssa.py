"""Safe set algorithm (SSA): the paper's high-rate safety filter (section 6).

Safety index of the robot point with respect to agent ``j``::

    phi_j = d_min^2 - d_j^2 - k * d_dot_j

With ``p = x_robot - x_agent`` and ``w = v_robot - v_agent`` (agents at constant velocity, as the
Kalman model predicts them), ``d = |p|`` and::

    d_dot  = p . w / d
    d_ddot = (|w|^2 - d_dot^2) / d + (p / d) . a_robot,      a_robot = B(x) u
    phi_dot = -2 d d_dot - k d_ddot = L_f phi + L_g phi u

    L_f phi = -2 d d_dot - k (|w|^2 - d_dot^2) / d
    L_g phi = -k (p / d)^T B(x)

Because the robot is second order, ``phi`` has relative degree one and each agent with
``phi_j >= 0`` adds one linear constraint ``L_f phi_j + L_g phi_j u <= -eta phi_j``. The filter
returns the admissible control nearest (in a weighted norm) to the tracking reference ``u_ref``;
see :mod:`hdagap_safety.qp2d` for the exact solver and the behaviour when no admissible control
exists.

Control weights: ``u`` mixes units (the unicycle's ``(a, omega)`` is m/s^2 and rad/s), so the
distance to ``u_ref`` is measured in controls normalised by the model's limits, i.e.
``W = diag(1 / u_max^2)``. A full-scale change of either component costs the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hdagap_msgs_py.kinematics import HolonomicModel, RobotModel, UnicycleModel
from hdagap_msgs_py.types import FloatArray, RobotState
from hdagap_msgs_py.validation import NON_NEGATIVE, POSITIVE, Bound, require
from hdagap_safety.escape import EscapeParams
from hdagap_safety.qp2d import solve_box_qp_2d

_MIN_DISTANCE_M = 1e-9
"""Distances are floored here so that the safety index stays finite at a coincident agent."""

_MODIFIED_TOL = 1e-12
"""A filtered control differing from the clipped reference by less than this counts as unchanged."""


@dataclass(frozen=True)
class SSAParams:
    """Parameters of the safe set algorithm (the paper's values by default).

    Attributes:
        d_min_m: minimum distance of the safety index (collision at 0.05 m, so 0.05 m of margin).
        k: velocity gain of the safety index, in seconds: how strongly closing speed counts.
        eta: required decay rate of an active safety index, in 1/s (``phi_dot <= -eta phi``).
        control_weights: diagonal of ``W`` in ``(u - u_ref)^T W (u - u_ref)``; ``None`` means
            ``1 / u_max^2`` per component from the model's limits (see the module docstring).
        escape: the reference used instead of the plan's on infeasible steps (not in the
            paper; :mod:`hdagap_safety.escape`).
    """

    d_min_m: float = 0.1
    k: float = 0.1
    eta: float = 0.5
    control_weights: tuple[float, float] | None = None
    escape: EscapeParams = field(default_factory=EscapeParams)

    def __post_init__(self) -> None:
        require(
            self,
            "SSA",
            d_min_m=POSITIVE,
            k=NON_NEGATIVE,
            eta=POSITIVE,
            control_weights=Bound(
                "unset or two positive weights",
                lambda w: w is None or (len(w) == 2 and min(w) > 0),
            ),
        )


@dataclass(frozen=True)
class SSAInfo:
    """What one call of :meth:`SSAFilter.filter` did.

    Attributes:
        modified: the safety constraints changed the (bounds-clipped) reference control.
        infeasible: no admissible control met every active constraint; the returned control
            minimises the largest violation instead.
        n_active: number of agents with ``phi >= 0`` (one constraint each).
        max_phi: largest safety index over all agents, m^2 (``-inf`` with no agents).
        max_violation: by how much the worst active constraint is still exceeded, i.e.
            ``max_j (phi_dot_j + eta phi_j)``, m^2/s; 0 when feasible.
        n_ignored: agents left out because their position or velocity is not finite (no
            constraint can be formed from them).
    """

    modified: bool
    infeasible: bool
    n_active: int
    max_phi: float
    max_violation: float = 0.0
    n_ignored: int = 0


def safety_index(rel_pos: FloatArray, rel_vel: FloatArray, d_min: float, k: float) -> FloatArray:
    """Safety index ``phi = d_min^2 - d^2 - k d_dot`` per agent.

    Args:
        rel_pos: relative positions, shape (m, 2), m.
        rel_vel: their time derivatives, shape (m, 2), m/s (same sign convention as ``rel_pos``).
        d_min: minimum distance, m.
        k: velocity gain, s.

    Returns:
        ``phi``, shape (m,), m^2; non-negative means the constraint is active.
    """
    d = np.maximum(_row_norms(rel_pos), _MIN_DISTANCE_M)
    d_dot = np.add.reduce(rel_pos * rel_vel, axis=1) / d
    return d_min**2 - d**2 - k * d_dot


def _row_norms(rows: FloatArray) -> FloatArray:
    """``np.linalg.norm(rows, axis=1)`` (the same arithmetic) without its dispatch, which costs
    more than the sum for a few dozen rows."""
    return np.sqrt(np.add.reduce(rows * rows, axis=1))


def safety_index_lie_derivatives(
    rel_pos: FloatArray, rel_vel: FloatArray, control_matrix: FloatArray, k: float
) -> tuple[FloatArray, FloatArray]:
    """``L_f phi`` and ``L_g phi`` such that ``phi_dot = L_f phi + L_g phi @ u``.

    Args:
        rel_pos: robot minus agent positions, shape (m, 2), m.
        rel_vel: robot minus agent velocities, shape (m, 2), m/s.
        control_matrix: ``B`` with robot acceleration ``B @ u``, shape (2, 2).
        k: velocity gain of the safety index, s.

    Returns:
        ``(L_f phi (m,), L_g phi (m, 2))`` in m^2/s and m^2/s per unit of control.
    """
    d = np.maximum(_row_norms(rel_pos), _MIN_DISTANCE_M)
    n = rel_pos / d[:, None]
    d_dot = np.add.reduce(n * rel_vel, axis=1)
    lf = -2.0 * d * d_dot - k * (np.add.reduce(rel_vel**2, axis=1) - d_dot**2) / d
    lg = -k * n @ control_matrix
    return lf, lg


def finite_agents(agents_xy: FloatArray, agents_vel: FloatArray) -> np.ndarray:
    """Which agents have a finite position and velocity (the others say nothing usable)."""
    return np.logical_and.reduce(np.isfinite(agents_xy), axis=1) & np.logical_and.reduce(
        np.isfinite(agents_vel), axis=1
    )


def control_scale(model: RobotModel) -> FloatArray:
    """Full-scale magnitude of each control component of ``model``.

    Raises:
        TypeError: for a model whose control components are unknown here.
    """
    lim = model.limits
    if isinstance(model, UnicycleModel):
        return np.array([lim.accel_max_mps2, lim.yaw_rate_max_radps])
    if isinstance(model, HolonomicModel):
        return np.array([lim.accel_max_mps2, lim.accel_max_mps2])
    raise TypeError(f"no control scale known for robot model {model.name!r}")


class SSAFilter:
    """Minimally modifies a reference control so that no agent's safety index may grow."""

    def __init__(self, model: RobotModel, params: SSAParams | None = None) -> None:
        """Set up the filter.

        Args:
            model: robot model giving ``B(x)`` and the admissible control box.
            params: SSA parameters; the paper's values if omitted.
        """
        self.model = model
        self.params = params or SSAParams()
        if self.params.control_weights is None:
            self.weights = 1.0 / control_scale(model) ** 2
        else:
            self.weights = np.asarray(self.params.control_weights, dtype=float)

    def filter(
        self,
        state: RobotState,
        u_ref: FloatArray,
        agents_xy: FloatArray,
        agents_vel: FloatArray,
        dt_s: float,
    ) -> tuple[FloatArray, SSAInfo]:
        """Return the safe control nearest to ``u_ref`` and what was done.

        Args:
            state: current robot state (odom frame).
            u_ref: reference control, shape (2,), in the model's control units.
            agents_xy: estimated agent centres, shape (m, 2), m.
            agents_vel: estimated agent velocities, shape (m, 2), m/s.
            dt_s: control period, s (sets the admissible control box).

        Returns:
            ``(u, info)``; ``u`` is always inside ``model.control_bounds(state, dt_s)``.
        """
        lo, hi = self.model.control_bounds(state, dt_s)
        u_ref = np.asarray(u_ref, dtype=float)
        # (np.minimum / np.maximum are np.clip without its wrapper's cost, here once a step.)
        u_clipped = np.minimum(np.maximum(u_ref, lo), hi)
        agents_xy = np.asarray(agents_xy, dtype=float).reshape(-1, 2)
        agents_vel = np.asarray(agents_vel, dtype=float).reshape(-1, 2)
        finite = finite_agents(agents_xy, agents_vel)
        n_ignored = len(finite) - int(np.count_nonzero(finite))
        if n_ignored:
            agents_xy, agents_vel = agents_xy[finite], agents_vel[finite]
        if len(agents_xy) == 0:
            return u_clipped, SSAInfo(False, False, 0, -math.inf, n_ignored=n_ignored)

        p = self.params
        rel_pos = state.position - agents_xy
        rel_vel = state.velocity - agents_vel
        phi = safety_index(rel_pos, rel_vel, p.d_min_m, p.k)
        max_phi = float(phi.max())
        active = phi >= 0.0
        n_active = int(np.count_nonzero(active))
        if n_active == 0:
            return u_clipped, SSAInfo(False, False, 0, max_phi, n_ignored=n_ignored)

        lf, lg = safety_index_lie_derivatives(
            rel_pos[active], rel_vel[active], self.model.control_matrix(state), p.k
        )
        solution = solve_box_qp_2d(u_ref, self.weights, lo, hi, lg, -p.eta * phi[active] - lf)
        modified = bool(np.max(np.abs(solution.u - u_clipped)) > _MODIFIED_TOL)
        return solution.u, SSAInfo(
            modified, not solution.feasible, n_active, max_phi, solution.max_violation, n_ignored
        )
