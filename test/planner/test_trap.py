"""Room to escape after a plan's end (``hdagap_planner.trap``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdagap_planner.trap import escape_room

ORIGIN = np.zeros(2)


def _closing_ring(bearings_rad: list[float], radius_m: float, inward_mps: float) -> float:
    """The room at the origin among agents ``radius_m`` away walking at it, for a robot of
    0.02 m/s over 5 s."""
    unit = np.column_stack([np.cos(bearings_rad), np.sin(bearings_rad)])
    return escape_room(ORIGIN, radius_m * unit, -inward_mps * unit, v_max_mps=0.02, horizon_s=5.0)


def test_no_agents_leave_infinite_room() -> None:
    assert math.isinf(_closing_ring([], 0.1, 0.0))


def test_a_standing_agent_leaves_the_room_it_leaves_now() -> None:
    # Driving straight away from it keeps the distance it has now, and nothing does better.
    assert _closing_ring([0.3], 0.08, 0.0) == pytest.approx(0.08)


def test_a_closing_ring_leaves_less_room_than_one_open_on_a_side() -> None:
    # Four agents 0.15 m away walking at the robot at 0.028 m/s, faster than its 0.02 m/s:
    # every way out passes within 0.05 m (a collision) of one of them. Without the one at 0
    # rad, the robot leaves that way and its neighbours, closing from the sides, stay further.
    quarter = math.pi / 2
    closed = _closing_ring([0.0, quarter, 2 * quarter, 3 * quarter], 0.15, 0.028)
    open_on_a_side = _closing_ring([quarter, 2 * quarter, 3 * quarter], 0.15, 0.028)
    assert closed < 0.05
    assert open_on_a_side > closed + 0.03
