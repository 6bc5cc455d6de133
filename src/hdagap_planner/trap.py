"""Room to escape after a plan's end: the paper's "detect future traps", at the planner's level.

The paper names its own remaining collisions: converging agents leave the SSA no feasible
control, and a plan that was open within its horizon may end where no way out is left. Its
proposed remedy, detecting such traps ahead, is scored here. :func:`escape_room` asks of a
plan's end point how close the predicted agents would come, over the next ``horizon_s``, along
the best of a fan of full-speed headings or standing still; the planner (with
``PlannerParams.escape_room_weight > 0``) charges each candidate what that room falls short of
``escape_room_m``. Agents keep the velocities the plan predicts them with; the robot is a
point moving at once at full speed (no turn, no ramp), so the room is an optimistic bound on
what the robot can reach, and a small one means that no way out is left.
"""

from __future__ import annotations

import numpy as np

from hdagap_msgs_py.types import FloatArray
from hdagap_safety.escape import paths_clearance


def escape_room(
    end_xy_m: FloatArray,
    agents_xy_m: FloatArray,
    agents_vel_mps: FloatArray,
    *,
    v_max_mps: float,
    horizon_s: float,
    n_headings: int = 36,
    n_samples: int = 21,
) -> float:
    """The best closest approach of the agents to a robot leaving ``end_xy_m``, m.

    Args:
        end_xy_m: where the robot is (a plan's end), shape (2,), m.
        agents_xy_m: agent centres at that time, shape (m, 2), m.
        agents_vel_mps: their velocities, shape (m, 2), m/s.
        v_max_mps: the robot's speed along each heading, m/s.
        horizon_s: how far ahead, s.
        n_headings: headings, evenly spaced over the full circle (standing still is scored too).
        n_samples: time samples in ``[0, horizon_s]``.

    Returns:
        ``max`` over the headings and standing still of the ``min`` over time and agents of the
        centre distance; never more than the distance to the nearest agent now; ``inf`` with
        no agents.
    """
    headings = np.linspace(0.0, 2 * np.pi, n_headings, endpoint=False)
    moves = np.vstack([np.column_stack([np.cos(headings), np.sin(headings)]), np.zeros((1, 2))])
    t = np.linspace(0.0, horizon_s, n_samples)
    paths = np.asarray(end_xy_m, dtype=float) + v_max_mps * t[None, :, None] * moves[:, None]
    # The escape heading's closest approach, per path; the best of them is the room.
    return float(paths_clearance(paths, t, agents_xy_m, agents_vel_mps).max())
