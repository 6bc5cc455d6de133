"""Property-based: the SSA's control always lies inside the model's admissible box.

For random robot states, tracks (near, far, coincident, non-finite) and reference controls
(inside or far outside the limits), the filtered control is inside
``model.control_bounds(state, dt)``; so is the command it becomes, within the robot's limits.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from hdagap_msgs_py.kinematics import RobotLimits, make_robot_model, rotation_matrix
from hdagap_msgs_py.types import RobotState
from hdagap_safety.ssa import SSAFilter, SSAParams

LIMITS = RobotLimits(v_max_mps=0.02, accel_max_mps2=0.1, yaw_rate_max_radps=2.0)
DT = 0.1
TOL = 1e-9

coordinate = st.one_of(st.floats(-0.3, 0.3), st.sampled_from([0.0, math.nan, math.inf, -math.inf]))


@settings(max_examples=100, deadline=None)
@given(
    model_name=st.sampled_from(["unicycle", "holonomic"]),
    x=st.floats(-1.0, 1.0),
    y=st.floats(-1.0, 1.0),
    yaw=st.floats(-math.pi, math.pi),
    speed=st.floats(0.0, 0.02),
    heading=st.floats(-math.pi, math.pi),
    u_ref=hnp.arrays(np.float64, 2, elements=st.floats(-100.0, 100.0)),
    agents=hnp.arrays(np.float64, st.tuples(st.integers(0, 12), st.just(4)), elements=coordinate),
    d_min=st.floats(0.01, 0.3),
    k=st.floats(0.0, 2.0),
)
def test_filtered_control_stays_in_the_box(
    model_name: str,
    x: float,
    y: float,
    yaw: float,
    speed: float,
    heading: float,
    u_ref: np.ndarray,
    agents: np.ndarray,
    d_min: float,
    k: float,
) -> None:
    model = make_robot_model(model_name, LIMITS)
    if model_name == "unicycle":
        vx, vy = speed * math.cos(yaw), speed * math.sin(yaw)
    else:
        # Inside the holonomic limits, which hold per axis of base_link; the state is in odom.
        body = speed * np.array([math.cos(heading), math.sin(heading)])
        vx, vy = (float(v) for v in rotation_matrix(yaw) @ body)
    state = RobotState(x, y, yaw, vx, vy)
    # Agents are placed relative to the robot, so that many are near enough to constrain it.
    xy = agents[:, :2] + np.array([x, y])
    vel = agents[:, 2:] * 0.1
    u, info = SSAFilter(model, SSAParams(d_min_m=d_min, k=k)).filter(state, u_ref, xy, vel, DT)
    lo, hi = model.control_bounds(state, DT)
    assert np.all(np.isfinite(u))
    assert np.all(u >= lo - TOL) and np.all(u <= hi + TOL)
    assert info.n_ignored == int(np.count_nonzero(~np.isfinite(agents).all(axis=1)))
    cmd = model.command_from_control(state, u, DT)
    if model_name == "unicycle":
        assert -TOL <= cmd.linear_x_mps <= LIMITS.v_max_mps + TOL
        assert abs(cmd.angular_z_radps) <= LIMITS.yaw_rate_max_radps + TOL
    else:
        # /cmd_vel is in base_link, where the holonomic limits hold.
        assert max(abs(cmd.linear_x_mps), abs(cmd.linear_y_mps)) <= LIMITS.v_max_mps + TOL
