"""The planner's candidates: the straight line to the goal beside the gap trajectories, and
the room to escape they leave."""

from __future__ import annotations

import numpy as np
import pytest

from hdagap_msgs_py.types import empty_tracks
from hdagap_planner.cfs import max_violation
from hdagap_planner.planner import HDAGapPlanner, PlannerParams, PlanResult
from hdagap_planner.trap import escape_room

ORIGIN = np.zeros(2)
GOAL = np.array([0.0, 1.0])


def _ring(n: int, radius_m: float, inward_mps: float, offset: float = 0.5) -> np.ndarray:
    """``n`` agents on a ring around the origin walking to its centre; with the default
    ``offset`` none is straight ahead (the goal's bearing), with ``offset=0`` one is."""
    bearing = 2 * np.pi * (np.arange(n) + offset) / n
    tracks = empty_tracks(n)
    tracks["id"] = np.arange(1, n + 1)
    tracks["x"], tracks["y"] = radius_m * np.cos(bearing), radius_m * np.sin(bearing)
    tracks["vx"], tracks["vy"] = -inward_mps * np.cos(bearing), -inward_mps * np.sin(bearing)
    tracks["radius"] = 0.05
    return tracks


def _plan(tracks: np.ndarray, **params: object) -> tuple[HDAGapPlanner, PlanResult]:
    planner = HDAGapPlanner(PlannerParams(**params))  # type: ignore[arg-type]
    return planner, planner.plan(ORIGIN, 0.0, tracks, 0.0, None, GOAL)


def test_a_closing_ring_leaves_no_open_gap_and_adds_the_straight_line() -> None:
    # Four agents 0.15 m away closing in at 0.02 m/s: the four gaps between their 0.06 m
    # inflated circles close within the 3 s horizon.
    tracks = _ring(4, 0.15, 0.02)
    planner, result = _plan(tracks, straight_line="closed")
    _, closed_only = _plan(tracks, straight_line="never")
    assert result.no_open_gap and closed_only.no_open_gap and not result.straight_line
    # The closed-gap trajectories stay candidates, and the straight line joins them.
    assert len(closed_only.candidates) == 4
    assert len(result.candidates) == 5
    np.testing.assert_allclose(result.candidates[-1], planner.straight_line(ORIGIN, GOAL))
    # A mode without CFS to bend the line around the agents keeps the closed gaps only.
    _, dagap = _plan(tracks, mode="dagap")
    assert dagap.no_open_gap and len(dagap.candidates) == 4


@pytest.mark.parametrize("inward_mps", [0.0, -0.01])
def test_gaps_that_stay_open_get_no_straight_line_when_closed(inward_mps: float) -> None:
    # A wider ring standing or walking apart: its gaps stay open, and only they are candidates.
    tracks = _ring(4, 0.18, inward_mps)
    _, result = _plan(tracks, straight_line="closed")
    _, closed_only = _plan(tracks, straight_line="never")
    assert not result.no_open_gap
    assert len(result.candidates) == len(closed_only.candidates) == 4


def test_the_straight_line_joins_open_plans_when_always() -> None:
    tracks = _ring(4, 0.18, 0.0)
    planner, always = _plan(tracks, straight_line="always")
    _, closed = _plan(tracks, straight_line="closed")
    assert not always.no_open_gap and not closed.no_open_gap
    assert len(always.candidates) == len(closed.candidates) + 1
    np.testing.assert_allclose(always.candidates[-1], planner.straight_line(ORIGIN, GOAL))


def test_a_straight_line_clear_within_the_horizon_beats_a_sideways_gap() -> None:
    # An agent standing 0.15 m straight ahead blocks the goal's bearing, so every gap is
    # sideways; the 0.057 m the line covers in the horizon stay 0.09 m from it, more than its
    # 0.06 m safe distance.
    tracks = _ring(4, 0.15, 0.0, offset=0.0)
    planner, always = _plan(tracks, straight_line="always")
    _, closed = _plan(tracks, straight_line="closed")
    assert not closed.no_open_gap
    line = planner.straight_line(ORIGIN, GOAL)
    np.testing.assert_allclose(always.chosen, line, atol=5e-4)  # CFS smooths the end
    assert np.hypot(*(closed.chosen[-1] - GOAL)) > np.hypot(*(line[-1] - GOAL)) + 0.01


def test_unknown_straight_line_value_is_refused() -> None:
    with pytest.raises(ValueError, match="straight_line"):
        PlannerParams(straight_line="sometimes")


def test_a_line_bent_around_an_agent_beats_a_retreating_gap() -> None:
    # An agent 0.07 m straight ahead and two beside: the gaps lead sideways and back. CFS bends
    # the line around the agent, clear of every safe distance; how far it had to move the line
    # (its reference cost) is larger than the distance it gains on the gap, so counting that
    # term would choose the retreat. The line's score leaves it out.
    tracks = empty_tracks(3)
    tracks["id"] = [1, 2, 3]
    tracks["x"], tracks["y"] = [0.0, 0.12, -0.12], [0.07, 0.05, 0.05]
    tracks["radius"] = 0.05
    planner, always = _plan(tracks)
    _, never = _plan(tracks, straight_line="never")
    line = planner.straight_line(ORIGIN, GOAL)
    centers, radii = planner.predict_agents(ORIGIN, 0.0, tracks, 0.0, None)
    bent = planner._cfs.optimize(line, centers, radii)
    np.testing.assert_allclose(always.reference, line)
    assert np.abs(always.chosen - line).max() > 0.02
    assert max_violation(always.chosen, centers, radii) == 0.0
    assert never.chosen[-1][1] < 0.0  # the best gap retreats
    gain_m = np.hypot(*(never.chosen[-1] - GOAL)) - np.hypot(*(always.chosen[-1] - GOAL))
    assert 0.0 < gain_m < bent.reference_cost


def test_the_planner_charges_a_candidate_the_room_it_lacks() -> None:
    # Three agents 0.2 m away closing at 0.025 m/s: the straight line to the goal wins on its
    # end point's distance, and a gap trajectory ends with more room to escape. Charged for
    # room, the planner takes the gap.
    tracks = _ring(3, 0.2, 0.025)
    planner, plain = _plan(tracks)
    _, charged = _plan(tracks, escape_room_weight=100.0)
    centers, _ = planner.predict_agents(ORIGIN, 0.0, tracks, 0.0, None)
    velocities = (centers[-1] - centers[-2]) / planner.params.dt_s

    def room(end_xy_m: np.ndarray) -> float:
        return escape_room(end_xy_m, centers[-1], velocities, v_max_mps=0.02, horizon_s=5.0)

    np.testing.assert_allclose(plain.reference, planner.straight_line(ORIGIN, GOAL))
    assert not np.allclose(charged.reference, plain.reference)
    assert room(charged.chosen[-1]) > room(plain.chosen[-1])
    # Off, as by default, the term costs nothing.
    assert planner.room_shortfall_cost(plain.chosen[-1], centers) == 0.0
