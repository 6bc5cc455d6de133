"""Stale plan, odometry and tracks stop the robot within its limits; fresh data resumes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdagap_bringup.stack import SafetyCore
from hdagap_msgs_py.kinematics import RobotLimits, make_robot_model
from hdagap_msgs_py.types import Plan, RobotState, VelocityCommand, empty_tracks
from hdagap_safety.reference import ReferenceParams
from hdagap_safety.ssa import SSAParams
from hdagap_safety.staleness import StalenessMonitor, StalenessParams, braking_command

LIMITS = RobotLimits(v_max_mps=0.02, accel_max_mps2=0.1, yaw_rate_max_radps=2.0)
DT = 0.1


def _core(model: str = "unicycle") -> SafetyCore:
    return SafetyCore(
        make_robot_model(model, LIMITS), ReferenceParams(), SSAParams(), DT, uses_ssa=True
    )


def _state(t: float, speed: float = 0.02, stamp: float | None = None) -> RobotState:
    return RobotState(0.0, 0.0, 0.0, speed, 0.0, t if stamp is None else stamp)


def _plan(t: float) -> Plan:
    """A straight plan along +x at full speed, taking over at ``t``."""
    steps = np.arange(31)[:, None] * np.array([0.002, 0.0])
    return Plan(t, DT, steps)


def test_braking_command_ramps_down_within_the_deceleration_limit() -> None:
    unicycle = make_robot_model("unicycle", RobotLimits(0.05, 0.1, 2.0))
    cmd = VelocityCommand(0.05, 0.0, 1.0)
    speeds = []
    for _ in range(8):
        cmd = braking_command(cmd, unicycle, DT)
        speeds.append(cmd.linear_x_mps)
        assert cmd.angular_z_radps == 0.0
    assert speeds[:5] == pytest.approx([0.04, 0.03, 0.02, 0.01, 0.0], abs=1e-12)
    assert speeds[5:] == [0.0, 0.0, 0.0]
    holonomic = make_robot_model("holonomic", LIMITS)
    diag = braking_command(VelocityCommand(0.02, -0.02, 0.0), holonomic, DT)
    assert math.hypot(0.02 - diag.linear_x_mps, -0.02 - diag.linear_y_mps) == pytest.approx(0.01)
    assert diag.linear_x_mps / diag.linear_y_mps == pytest.approx(-1.0)
    assert braking_command(VelocityCommand(math.nan), unicycle, DT) == VelocityCommand()


def test_monitor_reports_each_episode_once() -> None:
    monitor = StalenessMonitor(StalenessParams(plan_timeout_s=1.0))
    assert monitor.check(0.5, plan_stamp_s=0.0) == (frozenset(), ())
    assert monitor.check(1.1, plan_stamp_s=0.0) == (frozenset({"plan"}), ("plan",))
    assert monitor.check(1.2, plan_stamp_s=0.0) == (frozenset({"plan"}), ())
    # Another input's check leaves the plan's state alone.
    assert monitor.check(1.3, tracks_stamp_s=1.3)[0] == frozenset({"plan"})
    assert monitor.check(1.3, plan_stamp_s=1.3) == (frozenset(), ())
    assert monitor.check(2.5, plan_stamp_s=1.3)[1] == ("plan",)
    assert monitor.check(2.5, odom_age_s=math.nan)[1] == ("odom",)
    assert monitor.counters.values == {"stale_plan": 2, "stale_odom": 1}
    with pytest.raises(ValueError, match="scan_timeout_s"):
        StalenessParams(scan_timeout_s=0.0)


def test_fresh_inputs_follow_the_plan_and_a_stale_plan_is_dropped() -> None:
    core = _core()
    core.offer(_plan(0.0))
    fresh = core.step(0.5, _state(0.5), empty_tracks())
    assert fresh.linear_x_mps == pytest.approx(0.02)
    assert core.newly_stale == ()
    # Nothing new from the planner: at 1.1 s the plan (took over at 0) is stale, the robot
    # brakes as without a plan (SSA-filtered), once reported.
    stale = core.step(1.1, _state(1.1), empty_tracks())
    assert core.newly_stale == ("plan",)
    assert stale.linear_x_mps == pytest.approx(0.02 - LIMITS.accel_max_mps2 * DT)
    assert stale.angular_z_radps == 0.0
    core.step(1.2, _state(1.2, speed=0.01), empty_tracks())
    assert core.newly_stale == ()
    core.offer(_plan(1.3))
    resumed = core.step(1.3, _state(1.3, speed=0.0), empty_tracks())
    assert resumed.linear_x_mps > 0.0
    assert core.counters.values["stale_plan"] == 1
    assert core.controller.counters.values["no_plan"] == 2


def test_stale_odometry_brakes_blindly_and_resumes() -> None:
    core = _core()
    core.offer(_plan(0.0))
    assert core.step(0.1, _state(0.1), empty_tracks()).linear_x_mps == pytest.approx(0.02)
    ramp = [core.step(t, _state(t, stamp=0.1), empty_tracks()) for t in (0.7, 0.8, 0.9)]
    assert [c.linear_x_mps for c in ramp] == pytest.approx([0.01, 0.0, 0.0], abs=1e-12)
    assert all(c.angular_z_radps == 0.0 for c in ramp)
    assert core.counters.values["stale_odom"] == 1
    assert core.counters.values["stale_stop_steps"] == 3
    # Odometry that is not finite is no odometry either.
    bad = RobotState(math.nan, 0.0, 0.0, 0.0, 0.0, 1.0)
    core.offer(_plan(1.0))
    assert core.step(1.0, _state(1.0, speed=0.0), empty_tracks()).linear_x_mps > 0.0
    assert core.step(1.1, bad, empty_tracks()).linear_x_mps <= 0.01 + 1e-12
    assert core.counters.values["stale_odom"] == 2


def test_no_tracks_brakes_once_per_control_period_of_the_node_clock() -> None:
    core = _core()
    assert core.idle(5.0) is None  # nothing ever came: the robot was never commanded
    core.offer(_plan(0.0))
    core.step(0.1, _state(0.1), empty_tracks())
    assert core.idle(0.55) is None  # within scan_timeout_s
    first = core.idle(0.65)
    assert first is not None and first.linear_x_mps == pytest.approx(0.01)
    assert core.newly_stale == ("scan",)
    assert core.idle(0.7) is None  # the next ramp command is a control period later
    second = core.idle(0.75)
    assert second is not None and second.linear_x_mps == 0.0
    assert core.newly_stale == ()
    # Tracks again: control resumes and the episode ends.
    core.offer(_plan(0.8))
    assert core.step(0.8, _state(0.8, speed=0.0), empty_tracks()).linear_x_mps > 0.0
    assert core.staleness.stale == frozenset()
    # Tracks stamped long before the node's clock are stale themselves.
    late = core.step(0.9, _state(0.9), empty_tracks(), now_s=2.0)
    assert core.newly_stale == ("plan", "scan") and late.angular_z_radps == 0.0
    assert core.counters.values["stale_scan"] == 2


def test_clock_jumping_back_drops_the_plans() -> None:
    core = _core()
    core.offer(_plan(10.0))
    core.offer(_plan(10.5))
    core.step(10.0, _state(10.0), empty_tracks())
    assert core.active_plan is not None
    core.step(0.0, _state(0.0, speed=0.0), empty_tracks())
    assert core.active_plan is None
    assert core.counters.values["time_reset"] == 1
    # The old timeline's waiting plan is gone too: at 10.5 of the new one nothing takes over.
    core.step(10.5, _state(10.5, speed=0.0), empty_tracks())
    assert core.active_plan is None


def test_plans_that_cannot_be_followed_are_rejected() -> None:
    core = _core()
    core.offer(_plan(0.0))
    core.step(0.1, _state(0.1), empty_tracks())
    good = core.active_plan
    holed = _plan(0.2).positions_m.copy()
    holed[3, 1] = math.nan
    core.offer(Plan(0.2, DT, holed))
    core.offer(Plan(0.2, 0.0, _plan(0.2).positions_m))
    core.offer(Plan(math.inf, DT, _plan(0.2).positions_m))
    cmd = core.step(0.2, _state(0.2), empty_tracks())
    assert core.active_plan is good
    assert math.isfinite(cmd.linear_x_mps) and cmd.linear_x_mps == pytest.approx(0.02)
    assert core.counters.values["rejected_plans"] == 3
