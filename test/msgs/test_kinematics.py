"""Robot models: limits hold, commands round-trip, B u predicts the acceleration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdagap_msgs_py.kinematics import HolonomicModel, RobotLimits, UnicycleModel, make_robot_model
from hdagap_msgs_py.types import RobotState, VelocityCommand

DT = 0.1
UNI = UnicycleModel(RobotLimits(0.02, 0.1, 2.0))
HOLO = HolonomicModel(RobotLimits(0.02, 0.4))


def test_unicycle_respects_speed_accel_and_yaw_rate_limits():
    s = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
    s1 = UNI.step(s, VelocityCommand(1.0, 0.0, 10.0), DT)
    assert s1.speed_mps == pytest.approx(0.01)  # accel 0.1 m/s^2 for 0.1 s
    assert s1.yaw_rad == pytest.approx(0.2)  # 2 rad/s for 0.1 s
    for _ in range(10):
        s1 = UNI.step(s1, VelocityCommand(1.0, 0.0, 0.0), DT)
    assert s1.speed_mps == pytest.approx(0.02)
    # Never backwards.
    s2 = UNI.step(s1, VelocityCommand(-1.0, 0.0, 0.0), DT)
    s3 = UNI.step(s2, VelocityCommand(-1.0, 0.0, 0.0), DT)
    assert s3.speed_mps == pytest.approx(0.0)
    assert np.dot(s2.velocity, [math.cos(s2.yaw_rad), math.sin(s2.yaw_rad)]) >= 0


def test_holonomic_per_axis_limits():
    s = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
    s1 = HOLO.step(s, VelocityCommand(1.0, -1.0, 0.0), DT)
    assert s1.vx_mps == pytest.approx(0.02) and s1.vy_mps == pytest.approx(-0.02)
    assert s1.x_m == pytest.approx(0.002) and s1.y_m == pytest.approx(-0.002)


def _rotate(v, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


@pytest.mark.parametrize("yaw", [math.pi / 4, -2.0])
def test_holonomic_limits_hold_per_axis_of_base_link(yaw):
    # What a holonomic base does with /cmd_vel: each component in base_link is limited, whatever
    # the yaw, and the motion in odom is that velocity turned by the yaw.
    s = RobotState(0.0, 0.0, yaw, 0.0, 0.0)
    s1 = HOLO.step(s, VelocityCommand(1.0, -1.0, 0.0), DT)
    assert s1.body_velocity() == pytest.approx((0.02, -0.02))
    assert s1.velocity == pytest.approx(_rotate([0.02, -0.02], yaw))
    assert s1.speed_mps == pytest.approx(0.02 * math.sqrt(2.0))
    # The extreme controls the model admits are commands the base executes unclipped.
    for u in HOLO.control_bounds(s1, DT):
        cmd = HOLO.command_from_control(s1, u, DT)
        assert max(abs(cmd.linear_x_mps), abs(cmd.linear_y_mps)) <= 0.02 + 1e-12
        s2 = HOLO.step(s1, cmd, DT)
        assert s2.body_velocity() == pytest.approx((cmd.linear_x_mps, cmd.linear_y_mps))


@pytest.mark.parametrize("model", [UNI, HOLO])
def test_control_predicts_the_velocity_change(model):
    rng = np.random.default_rng(0)
    for _ in range(50):
        yaw = rng.uniform(-math.pi, math.pi)
        speed = rng.uniform(0.0, 0.02)
        v = (
            speed * np.array([math.cos(yaw), math.sin(yaw)])
            if model is UNI
            # The holonomic limits are per axis of base_link: a velocity inside them, in odom.
            else _rotate(rng.uniform(-0.02, 0.02, 2), yaw)
        )
        s = RobotState(0.0, 0.0, yaw, float(v[0]), float(v[1]))
        dt = 0.01  # B u is the acceleration: first order in dt
        lo, hi = model.control_bounds(s, dt)
        u = rng.uniform(lo, hi)
        s1 = model.step(s, model.command_from_control(s, u, dt), dt)
        predicted = s.velocity + model.control_matrix(s) @ u * dt
        # Second-order terms: a*dt*omega*dt + v*(omega*dt)^2/2 <= 0.001*0.02 + 0.02*0.02^2/2.
        assert np.allclose(s1.velocity, predicted, atol=2.5e-5)


def test_bounds_keep_the_speed_in_range():
    s = RobotState(0.0, 0.0, 0.0, 0.02, 0.0)
    _, hi = UNI.control_bounds(s, DT)
    assert hi[0] == pytest.approx(0.0)  # already at full speed
    s0 = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
    lo0, _ = UNI.control_bounds(s0, DT)
    assert lo0[0] == pytest.approx(0.0)  # cannot brake below zero


def test_unknown_model_and_bad_limits_are_rejected():
    with pytest.raises(ValueError, match="unknown robot model"):
        make_robot_model("tank", RobotLimits(1.0, 1.0))
    with pytest.raises(ValueError):
        RobotLimits(-1.0, 1.0)
    with pytest.raises(ValueError, match="v_min_mps"):
        RobotLimits(1.0, 1.0, 2.0, v_min_mps=0.5)


REVERSING = UnicycleModel(RobotLimits(1.0, 1.0, 2.0, v_min_mps=-0.5))


def test_a_reversing_unicycle_backs_up_to_its_reverse_limit():
    s = RobotState(0.0, 0.0, 0.0, 0.2, 0.0)
    for _ in range(12):
        s = REVERSING.step(s, VelocityCommand(-5.0, 0.0, 0.0), DT)
    # From +0.2 m/s at 1 m/s^2: at -0.5 m/s after 0.7 s, then held there.
    assert REVERSING.forward_speed_mps(s) == pytest.approx(-0.5)
    assert s.vx_mps == pytest.approx(-0.5) and s.speed_mps == pytest.approx(0.5)
    assert s.x_m < 0.0
    lo, _ = REVERSING.control_bounds(s, DT)
    assert lo[0] == pytest.approx(0.0)  # no faster backwards
    # The forward-only model brakes to rest from the same command.
    f = UNI.step(RobotState(0.0, 0.0, 0.0, 0.01, 0.0), VelocityCommand(-5.0, 0.0, 0.0), DT)
    assert UNI.forward_speed_mps(f) == 0.0


def test_control_predicts_the_velocity_change_when_reversing():
    rng = np.random.default_rng(1)
    for _ in range(50):
        yaw = rng.uniform(-math.pi, math.pi)
        speed = rng.uniform(-0.5, 1.0)
        s = RobotState(0.0, 0.0, yaw, speed * math.cos(yaw), speed * math.sin(yaw))
        dt = 0.01
        lo, hi = REVERSING.control_bounds(s, dt)
        u = rng.uniform(lo, hi)
        s1 = REVERSING.step(s, REVERSING.command_from_control(s, u, dt), dt)
        predicted = s.velocity + REVERSING.control_matrix(s) @ u * dt
        # Second-order terms: a*dt*omega*dt + v*(omega*dt)^2/2 <= 0.01*0.02 + 1*0.02^2/2.
        assert np.allclose(s1.velocity, predicted, atol=5e-4)
