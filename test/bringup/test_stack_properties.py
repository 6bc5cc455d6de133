"""Property-based: the navigation stack takes any scan without an exception.

Random scans mix agent returns with NaN, +-inf, negative, out-of-range values, random beam counts
and fields of view (partial, full, overlapping). Whatever comes in, the tracking core gives finite
tracks, no more than the beams it has seen, the planner finite plans, and the command stays
finite and within the robot's limits.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from hdagap_bringup.stack import NavigationStack, PlanningCore, StackParams, TrackingCore
from hdagap_msgs_py.types import LaserScanData, RobotState, empty_tracks
from hdagap_sim.scenarios import get_scenario
from hdagap_tracking.uncertainty import robust_safe_distances

SCENARIO = get_scenario("paper-20")
SPECIAL = st.sampled_from([math.nan, math.inf, -math.inf, -0.05, 0.0, 1e9, 0.5])
RANGE = st.one_of(st.floats(0.02, 0.2), SPECIAL)


@st.composite
def scans(draw: st.DrawFn, stamp_s: float, agent_xy: tuple[float, float]) -> LaserScanData:
    n = draw(st.one_of(st.integers(0, 5), st.integers(90, 400)))
    coverage = draw(st.sampled_from([2 * math.pi, math.pi, math.radians(270.0), 7.0]))
    increment = (coverage / n if n else 0.01) * draw(st.sampled_from([1.0, -1.0]))
    angle_min = draw(st.sampled_from([-math.pi, -0.5 * coverage, 0.3]))
    ranges = draw(hnp.arrays(np.float64, n, elements=RANGE))
    # An agent of radius 0.05 m at the same place in every scan of a sequence, where the beams
    # see it: so that detections occur and tracks get confirmed among the bad values.
    angles = angle_min + increment * np.arange(n)
    beams = np.column_stack([np.cos(angles), np.sin(angles)])
    along = beams @ np.asarray(agent_xy)
    disc = along**2 - (agent_xy[0] ** 2 + agent_xy[1] ** 2 - 0.05**2)
    hit = (disc >= 0) & (along > 0)
    ranges[hit] = along[hit] - np.sqrt(disc[hit])
    return LaserScanData(
        stamp_s=stamp_s,
        angle_min_rad=angle_min,
        angle_increment_rad=increment,
        range_min_m=draw(st.sampled_from([0.0, 0.01])),
        range_max_m=0.2,
        ranges_m=ranges,
        frame_id=draw(st.sampled_from(["base_scan", "laser"])),
    )


@st.composite
def scan_sequences(draw: st.DrawFn) -> list[LaserScanData]:
    stamps = [0.1 * k for k in range(1, 9)]
    if draw(st.booleans()):
        cut = draw(st.integers(2, 6))
        stamps = stamps[:cut] + [0.1 * k for k in range(1, 9 - cut)]  # a bag loop
    bearing, distance = draw(st.floats(-math.pi, math.pi)), draw(st.floats(0.08, 0.16))
    agent = (distance * math.cos(bearing), distance * math.sin(bearing))
    return [draw(scans(t, agent)) for t in stamps]


@settings(max_examples=60, deadline=None)
@given(sequence=scan_sequences())
def test_tracking_takes_any_scan(sequence: list[LaserScanData]) -> None:
    core = TrackingCore(*_tracking_params())
    most_beams = 0
    for scan in sequence:
        tracks = core.step(scan, RobotState(0.0, 0.0, 0.3, 0.0, 0.0, scan.stamp_s))
        # Tracks coast through a rejected (e.g. empty) scan, so the bound is the beams seen.
        most_beams = max(most_beams, len(scan.ranges_m))
        assert len(tracks) <= most_beams
        for name in ("x", "y", "vx", "vy"):
            assert np.isfinite(tracks[name]).all()
        assert np.isfinite(tracks["cov"]).all()


@settings(max_examples=40, deadline=None)
@given(sequence=scan_sequences(), model=st.sampled_from(["unicycle", "holonomic"]))
def test_planning_and_safety_take_any_scan(sequence: list[LaserScanData], model: str) -> None:
    scenario = SCENARIO if model == "unicycle" else get_scenario("paper-50-holonomic")
    robot = scenario.make_robot_model()
    stack = NavigationStack(
        StackParams.for_scenario(scenario), robot, scenario.goal_xy_m, scenario.dt_s
    )
    state = RobotState(0.0, -0.9, 1.0, 0.0, 0.0)
    most_beams = 0
    for scan in sequence:
        state = RobotState(state.x_m, state.y_m, state.yaw_rad, 0.0, 0.0, scan.stamp_s)
        cmd = stack.step(scan, state)
        values = (cmd.linear_x_mps, cmd.linear_y_mps, cmd.angular_z_radps)
        assert all(math.isfinite(v) for v in values)
        lim = robot.limits
        if model == "unicycle":
            assert 0.0 <= cmd.linear_x_mps <= lim.v_max_mps + 1e-12
            assert abs(cmd.angular_z_radps) <= lim.yaw_rate_max_radps + 1e-12
        else:
            # The holonomic limits are per axis of base_link, the frame /cmd_vel is in.
            assert abs(cmd.linear_x_mps) <= lim.v_max_mps + 1e-12
            assert abs(cmd.linear_y_mps) <= lim.v_max_mps + 1e-12
        plan = stack.active_plan
        if plan is not None:
            assert np.isfinite(plan.positions_m).all()
        most_beams = max(most_beams, len(scan.ranges_m))
        assert len(stack.tracker.tracks()) <= most_beams


def _tracking_params():  # type: ignore[no-untyped-def]
    params = StackParams.for_scenario(SCENARIO)
    return params.detector, params.tracker


finite_or_not = st.one_of(
    st.floats(-0.3, 0.3), st.sampled_from([math.nan, math.inf, -math.inf, 1e300])
)


# Velocities of 1e300 m/s overflow to inf in the predictions, which then lie nowhere near.
@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@settings(max_examples=50, deadline=None)
@given(
    table=hnp.arrays(np.float64, st.tuples(st.integers(0, 10), st.just(5)), elements=finite_or_not),
    variance=st.sampled_from([1e-6, 1e-3, math.nan, math.inf]),
)
def test_planning_takes_any_track_table(table: np.ndarray, variance: float) -> None:
    """Tracks as they may arrive on the wire: any values, near the robot or not."""
    params = StackParams.for_scenario(SCENARIO)
    tracks = empty_tracks(len(table))
    tracks["id"] = np.arange(len(table))
    for i, name in enumerate(("x", "y", "vx", "vy", "radius")):
        tracks[name] = table[:, i]
    tracks["y"] -= 0.9  # around the robot
    tracks["cov"][:, range(4), range(4)] = variance
    safe = robust_safe_distances(tracks, params.uncertainty, 0.0)
    assert np.isfinite(safe.d_safe_m).all()
    core = PlanningCore(params.planner, replace(params.schedule, latency_steps=0), (0.3, 0.9))
    result = core.step(0.0, RobotState(0.0, -0.9, 1.0, 0.0, 0.0), tracks, safe)
    assert result is not None
    assert np.isfinite(result.plan.positions_m).all()
    # CFS bounds each step by an octagon (half-width reach_fraction * v_max * dt), whose
    # corners lie 1 / cos(pi / 8) further out; OSQP meets rows to eps_abs in reach units.
    reach = params.planner.v_max_mps * params.planner.dt_s
    corner = params.planner.cfs.reach_fraction * reach / math.cos(math.pi / 8)
    steps = np.linalg.norm(np.diff(result.plan.positions_m, axis=0), axis=1)
    assert steps.max(initial=0.0) <= max(reach, corner) + 1e-4 * reach  # OSQP tolerance
