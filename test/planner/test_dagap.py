"""DAGap trajectory synthesis: gap closing, gap birth and the potential field."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdagap_planner.dagap import DAGapParams, potential_field_step, synthesize_trajectories
from hdagap_planner.gaps import GapParams

N = 30
DT = 0.1


def _predict(xy: np.ndarray, vel: np.ndarray) -> np.ndarray:
    t = DT * np.arange(N + 1)
    return xy[None] + t[:, None, None] * vel[None]


def test_potential_field_moves_one_step_towards_goal_and_away_from_agents():
    params = DAGapParams(step_m=0.002)
    pos = np.zeros((1, 2))
    free = potential_field_step(pos, np.array([[0.0, 1.0]]), np.zeros((0, 2)), np.zeros(0), params)
    np.testing.assert_allclose(free, [[0.0, 0.002]])
    # An agent just right of the path pushes the step to the left.
    pushed = potential_field_step(
        pos, np.array([[0.0, 1.0]]), np.array([[0.07, 0.01]]), np.array([0.06]), params
    )
    assert pushed[0, 0] < 0
    assert math.hypot(*pushed[0]) == pytest.approx(0.002)


def test_closing_gap_is_dropped_and_static_gap_keeps_it():
    # Two agents ahead converge on the robot's heading: their gap closes during the horizon.
    xy = np.array([[-0.13, 0.15], [0.13, 0.15]])
    vel = np.array([[0.03, 0.0], [-0.03, 0.0]])
    centers = _predict(xy, vel)
    radii = np.full((N + 1, 2), 0.06)
    goal = np.array([0.0, 1.0])
    gp = GapParams(virtual_span_min_rad=2 * math.pi)

    def north_open(dynamic: bool) -> bool:
        trajs = synthesize_trajectories(
            np.zeros(2), goal, centers, radii, gp, DAGapParams(), dynamic=dynamic
        )
        return any(t.is_open and t.gap.start_rad < math.pi / 2 < t.gap.end_rad for t in trajs)

    assert north_open(dynamic=False)  # SGap sees the current gap
    assert not north_open(dynamic=True)  # DAGap knows it will close


def test_gap_born_during_horizon_gets_a_split_trajectory():
    # Two overlapping agents ahead separate: a gap towards the goal opens during the horizon.
    xy = np.array([[-0.02, 0.15], [0.02, 0.15]])
    vel = np.array([[-0.03, 0.0], [0.03, 0.0]])
    centers = _predict(xy, vel)
    radii = np.full((N + 1, 2), 0.05)
    gp = GapParams(virtual_span_min_rad=2 * math.pi, min_width_m=0.05)
    trajs = synthesize_trajectories(
        np.zeros(2), np.array([0.0, 1.0]), centers, radii, gp, DAGapParams()
    )
    born = [t for t in trajs if t.born_step > 0 and t.is_open]
    assert born, "the opening gap should spawn a trajectory"
    t = born[0]
    assert t.gap.start_rad < math.pi / 2 < t.gap.end_rad
    pts = t.as_array(N)
    assert pts.shape == (N + 1, 2)
    # It was split from an existing trajectory: identical up to its birth step.
    parent_prefix = pts[: t.born_step]
    assert any(
        np.allclose(o.as_array(N)[: t.born_step], parent_prefix) for o in trajs if o is not t
    )


def test_trajectories_respect_the_step_length():
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.2, 0.2, (8, 2))
    xy[np.hypot(*xy.T) < 0.08] += 0.1
    vel = rng.uniform(-0.02, 0.02, (8, 2))
    params = DAGapParams(step_m=0.0019)
    trajs = synthesize_trajectories(
        np.zeros(2),
        np.array([0.3, 1.0]),
        _predict(xy, vel),
        np.full((N + 1, 8), 0.06),
        GapParams(),
        params,
    )
    assert trajs
    for t in trajs:
        steps = np.hypot(*np.diff(t.as_array(N), axis=0).T)
        assert np.all(steps <= params.step_m + 1e-12)
