"""Tangent points and gap detection on hand-built scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdagap_planner.egocircle import inflated_egocircle, tangent_points
from hdagap_planner.gaps import GapParams, detect_gaps, free_intervals

ORIGIN = np.zeros(2)


def test_tangent_points_are_tangent():
    centers = np.array([[0.3, 0.1], [-0.2, 0.25]])
    radii = np.array([0.06, 0.1])
    ego = inflated_egocircle(ORIGIN, centers, radii)
    right, left = tangent_points(ORIGIN, ego)
    for pts in (right, left):
        # On the circle ...
        np.testing.assert_allclose(np.hypot(*(pts - centers).T), radii, atol=1e-12)
        # ... and the radius there is perpendicular to the line of sight.
        np.testing.assert_allclose(
            np.einsum("kd,kd->k", pts - centers, pts - ORIGIN), 0.0, atol=1e-12
        )
    # Right tangent is clockwise of the bearing, left counter-clockwise.
    bearing = np.arctan2(centers[:, 1], centers[:, 0])
    assert np.all(np.arctan2(right[:, 1], right[:, 0]) < bearing)
    assert np.all(np.arctan2(left[:, 1], left[:, 0]) > bearing)
    np.testing.assert_allclose(ego.half_width_rad, np.arcsin(radii / np.hypot(*centers.T)))


def test_origin_inside_circle_blocks_a_half_plane():
    ego = inflated_egocircle(ORIGIN, np.array([[0.02, 0.0]]), np.array([0.05]))
    assert ego.half_width_rad[0] == pytest.approx(math.pi / 2)
    assert ego.tangent_range_m[0] == 0.0


def _circle_at(bearing_deg: float, rng: float = 0.15) -> list[float]:
    b = math.radians(bearing_deg)
    return [rng * math.cos(b), rng * math.sin(b)]


def test_free_intervals_handle_wrap_and_overlap():
    # Two overlapping circles straddling +-pi form one block; a third stands alone at 0 degrees.
    centers = np.array([_circle_at(175), _circle_at(-170), _circle_at(0)])
    ego = inflated_egocircle(ORIGIN, centers, np.full(3, 0.05))
    free = free_intervals(ego)
    assert len(free) == 2
    total_free = sum(e - s for s, e, _, _ in free)
    blocked = (ego.left_rad[2] - ego.right_rad[2]) + (
        ego.left_rad[1] + 2 * math.pi - ego.right_rad[0]
    )
    assert total_free == pytest.approx(2 * math.pi - blocked)
    # Each free interval is bounded by the left edge of one circle and the right edge of another.
    for s, e, i_s, i_e in free:
        assert math.remainder(s - ego.left_rad[i_s], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
        assert math.remainder(e - ego.right_rad[i_e], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_fully_surrounded_has_no_free_interval():
    centers = np.array([_circle_at(a, 0.08) for a in range(0, 360, 40)])
    assert free_intervals(inflated_egocircle(ORIGIN, centers, np.full(len(centers), 0.05))) == []


def test_gap_between_two_agents_and_its_goal():
    params = GapParams(virtual_span_min_rad=2 * math.pi)  # no virtual agents: isolate the pair
    centers = np.array([_circle_at(45), _circle_at(135)])
    goal = np.array([0.0, 1.0])
    gaps = detect_gaps(ORIGIN, centers, np.full(2, 0.06), goal, params)
    # One gap between the agents (around 90 deg) and the wide span behind the robot.
    north = [g for g in gaps if g.start_rad < math.pi / 2 < g.end_rad]
    assert len(north) == 1
    g = north[0]
    assert g.goal_xy_m == pytest.approx([0.0, 0.2])  # goal bearing is inside: straight through
    assert np.hypot(*g.start_xy_m) == pytest.approx(math.sqrt(0.15**2 - 0.06**2))


def test_goal_bearing_is_clamped_into_the_gap():
    params = GapParams(virtual_span_min_rad=2 * math.pi, goal_margin_rad=math.radians(5))
    centers = np.array([_circle_at(45), _circle_at(135)])
    gaps = detect_gaps(ORIGIN, centers, np.full(2, 0.06), np.array([1.0, 0.0]), params)
    north = next(g for g in gaps if g.start_rad < math.pi / 2 < g.end_rad)
    bearing = math.atan2(north.goal_xy_m[1], north.goal_xy_m[0])
    assert bearing == pytest.approx(north.start_rad + math.radians(5))


def test_thresholds_reject_narrow_gaps():
    centers = np.array([_circle_at(60), _circle_at(120)])
    radii = np.full(2, 0.06)
    wide = GapParams(
        virtual_span_min_rad=2 * math.pi, angle_threshold_rad=math.radians(1), min_width_m=0.0
    )
    narrow_angle = GapParams(
        virtual_span_min_rad=2 * math.pi, angle_threshold_rad=math.radians(30), min_width_m=0.0
    )
    narrow_width = GapParams(
        virtual_span_min_rad=2 * math.pi, angle_threshold_rad=math.radians(1), min_width_m=0.12
    )

    def has_north(params: GapParams) -> bool:
        gaps = detect_gaps(ORIGIN, centers, radii, np.array([0.0, 1.0]), params)
        return any(g.start_rad < math.pi / 2 < g.end_rad for g in gaps)

    assert has_north(wide)
    assert not has_north(narrow_angle)  # the free angle is 60 - 2 * 23.6 deg < 30 deg
    assert not has_north(narrow_width)


def test_virtual_agents_split_a_wide_open_span():
    # One agent: 360 - 47 degrees free; virtual agents every ~90 degrees make several gaps.
    gaps = detect_gaps(
        ORIGIN, np.array([_circle_at(0)]), np.array([0.06]), np.array([0.0, 1.0]), GapParams()
    )
    assert len(gaps) >= 3
    assert all(g.width_rad < math.pi for g in gaps)


def test_gaps_from_a_whole_horizon_view_equal_those_computed_step_by_step():
    # The DAGap synthesis views every step of the horizon at once and hands each step's view to
    # detect_gaps: the gaps (virtual agents included) must be exactly those of the step alone.
    rng = np.random.default_rng(3)
    origin, goal = np.array([0.05, -0.1]), np.array([0.35, 0.95])
    centers = rng.uniform(-0.5, 0.5, (12, 9, 2))  # 12 steps, 9 agents
    radii = rng.uniform(0.04, 0.1, (12, 9))
    centers[4] = [[0.3, 0.0]] * 9  # a step with one wide free span: virtual agents
    views = inflated_egocircle(origin, centers, radii)
    compared = 0
    for i in range(len(centers)):
        alone = detect_gaps(origin, centers[i], radii[i], goal, GapParams())
        given = detect_gaps(origin, centers[i], radii[i], goal, GapParams(), ego=views[i])
        assert len(given) == len(alone)
        for a, b in zip(alone, given, strict=True):
            assert (a.start_rad, a.end_rad) == (b.start_rad, b.end_rad)
            for name in ("start_xy_m", "end_xy_m", "goal_xy_m"):
                assert np.array_equal(getattr(a, name), getattr(b, name))
        compared += len(alone)
    assert compared >= 12


def test_joined_views_hold_both_sets_of_circles_in_order():
    a = inflated_egocircle(ORIGIN, np.array([[0.3, 0.0]]), np.array([0.05]))
    b = inflated_egocircle(ORIGIN, np.array([[0.0, 0.4], [-0.2, 0.0]]), 0.06)
    both = inflated_egocircle(
        ORIGIN, np.array([[0.3, 0.0], [0.0, 0.4], [-0.2, 0.0]]), np.array([0.05, 0.06, 0.06])
    )
    joined = a.joined(b)
    for name in ("bearing_rad", "half_width_rad", "tangent_range_m"):
        assert np.array_equal(getattr(joined, name), getattr(both, name))
