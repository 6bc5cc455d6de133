"""Robot motion models shared by the simulator (to integrate) and the safety filter (to predict).

Both models are second order in the sense the paper's SSA needs: the control is an acceleration
(``u``), so the world-frame acceleration of the robot point is ``B(state) @ u`` and the safety
index ``phi = d_min^2 - d^2 - k * d_dot`` has relative degree one.

* :class:`UnicycleModel` (the paper's robot): state (x, y, yaw, v), control ``u = (a, omega)``,
  ``v`` in ``[v_min, v_max]`` with ``v_min = 0`` (forward only, the paper's) unless the robot can
  reverse. Acceleration of the point: ``a * h + v * omega * h_perp``.
* :class:`HolonomicModel` (the authors' code): a point mass with ``u = (a_x, a_y)`` in
  ``base_link``, each velocity component in ``base_link`` in ``[-v_max, v_max]``. Acceleration of
  the point: ``R(yaw) @ u``.

``/cmd_vel`` carries velocities, so a control is sent as the velocity it produces after one
control step (``v + a * dt``); :meth:`step` turns such a command back into bounded motion.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from hdagap_msgs_py.types import FloatArray, RobotState, VelocityCommand
from hdagap_msgs_py.validation import NON_NEGATIVE, NON_POSITIVE, POSITIVE, require


@dataclass(frozen=True)
class RobotLimits:
    """Actuation limits.

    Attributes:
        v_max_mps: unicycle: maximum forward speed; holonomic: maximum speed per axis of
            ``base_link``.
        accel_max_mps2: unicycle: maximum |dv/dt|; holonomic: maximum acceleration per axis of
            ``base_link``.
        yaw_rate_max_radps: unicycle only: maximum |omega|.
        v_min_mps: unicycle only: minimum forward speed, ``<= 0``; below zero the robot can
            drive backwards at up to ``-v_min_mps`` (0: forward only, the paper's robot).
    """

    v_max_mps: float
    accel_max_mps2: float
    yaw_rate_max_radps: float = 0.0
    v_min_mps: float = 0.0

    def __post_init__(self) -> None:
        require(
            self,
            "robot limits",
            v_max_mps=POSITIVE,
            accel_max_mps2=POSITIVE,
            yaw_rate_max_radps=NON_NEGATIVE,
            v_min_mps=NON_POSITIVE,
        )

    @property
    def reverses(self) -> bool:
        """Whether the unicycle can drive backwards."""
        return self.v_min_mps < 0


class RobotModel(Protocol):
    # Read-only members: the models are frozen dataclasses, whose fields cannot be assigned.
    @property
    def name(self) -> str: ...

    @property
    def limits(self) -> RobotLimits: ...

    def step(self, state: RobotState, cmd: VelocityCommand, dt_s: float) -> RobotState: ...

    def control_matrix(self, state: RobotState) -> FloatArray: ...

    def control_bounds(self, state: RobotState, dt_s: float) -> tuple[FloatArray, FloatArray]: ...

    def command_from_control(
        self, state: RobotState, u: FloatArray, dt_s: float
    ) -> VelocityCommand: ...


def _heading(yaw: float) -> tuple[FloatArray, FloatArray]:
    h = np.array([np.cos(yaw), np.sin(yaw)])
    return h, np.array([-h[1], h[0]])


@dataclass(frozen=True)
class UnicycleModel:
    """Second-order unicycle: speed in ``[v_min, v_max]``, bounded acceleration and yaw rate."""

    limits: RobotLimits
    name: str = "unicycle"

    def forward_speed_mps(self, state: RobotState) -> float:
        """Signed speed along the heading (negative when reversing).

        A forward-only robot's is its speed, ``|velocity|`` (as the paper's robot has always
        been evaluated); one that can reverse projects its velocity on the heading.
        """
        if not self.limits.reverses:
            return state.speed_mps
        return float(np.dot(state.velocity, _heading(state.yaw_rad)[0]))

    def step(self, state: RobotState, cmd: VelocityCommand, dt_s: float) -> RobotState:
        """Integrate one step (semi-implicit Euler: speed and yaw first, then position)."""
        lim = self.limits
        v = float(np.dot(state.velocity, _heading(state.yaw_rad)[0]))
        dv = np.clip(cmd.linear_x_mps - v, -lim.accel_max_mps2 * dt_s, lim.accel_max_mps2 * dt_s)
        v_new = float(np.clip(v + dv, lim.v_min_mps, lim.v_max_mps))
        omega = float(np.clip(cmd.angular_z_radps, -lim.yaw_rate_max_radps, lim.yaw_rate_max_radps))
        yaw = float(
            np.arctan2(np.sin(state.yaw_rad + omega * dt_s), np.cos(state.yaw_rad + omega * dt_s))
        )
        h, _ = _heading(yaw)
        vel = v_new * h
        return RobotState(
            float(state.x_m + vel[0] * dt_s),
            float(state.y_m + vel[1] * dt_s),
            yaw,
            float(vel[0]),
            float(vel[1]),
            state.stamp_s + dt_s,
        )

    def control_matrix(self, state: RobotState) -> FloatArray:
        h, h_perp = _heading(state.yaw_rad)
        v = self.forward_speed_mps(state)
        return np.column_stack([h, v * h_perp])

    def control_bounds(self, state: RobotState, dt_s: float) -> tuple[FloatArray, FloatArray]:
        lim = self.limits
        v = self.forward_speed_mps(state)
        a_lo = max(-lim.accel_max_mps2, (lim.v_min_mps - v) / dt_s)
        a_hi = min(lim.accel_max_mps2, (lim.v_max_mps - v) / dt_s)
        a_hi = max(a_hi, a_lo)
        w = lim.yaw_rate_max_radps
        return np.array([a_lo, -w]), np.array([a_hi, w])

    def command_from_control(
        self, state: RobotState, u: FloatArray, dt_s: float
    ) -> VelocityCommand:
        return VelocityCommand(self.forward_speed_mps(state) + float(u[0]) * dt_s, 0.0, float(u[1]))


def rotation_matrix(yaw: float) -> FloatArray:
    """``R(yaw)``: turns a vector from ``base_link`` into ``odom``."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class HolonomicModel:
    """Point mass with per-axis velocity and acceleration limits; heading stays constant.

    The limits hold per axis of ``base_link``, as a holonomic base limits its ``/cmd_vel`` (and as
    ROS 2 velocity smoothers do), and the control ``u = (a_x, a_y)`` is an acceleration in
    ``base_link`` too: the acceleration in ``odom`` is ``R(yaw) @ u``. A command the safety
    filter sends is thus one the base executes unclipped at any yaw. (The authors' code limits
    each axis of the world frame; at the scenarios' yaw of pi/2 the two boxes are the same.)
    """

    limits: RobotLimits
    name: str = "holonomic"

    def step(self, state: RobotState, cmd: VelocityCommand, dt_s: float) -> RobotState:
        lim = self.limits
        v_body = np.array(state.body_velocity())
        v_cmd = np.array([cmd.linear_x_mps, cmd.linear_y_mps])
        dv = np.clip(v_cmd - v_body, -lim.accel_max_mps2 * dt_s, lim.accel_max_mps2 * dt_s)
        vel = rotation_matrix(state.yaw_rad) @ np.clip(v_body + dv, -lim.v_max_mps, lim.v_max_mps)
        return replace(
            state,
            x_m=float(state.x_m + vel[0] * dt_s),
            y_m=float(state.y_m + vel[1] * dt_s),
            vx_mps=float(vel[0]),
            vy_mps=float(vel[1]),
            stamp_s=state.stamp_s + dt_s,
        )

    def control_matrix(self, state: RobotState) -> FloatArray:
        return rotation_matrix(state.yaw_rad)

    def control_bounds(self, state: RobotState, dt_s: float) -> tuple[FloatArray, FloatArray]:
        lim = self.limits
        v = np.array(state.body_velocity())
        lo = np.maximum(-lim.accel_max_mps2, (-lim.v_max_mps - v) / dt_s)
        hi = np.minimum(lim.accel_max_mps2, (lim.v_max_mps - v) / dt_s)
        return lo, np.maximum(hi, lo)

    def command_from_control(
        self, state: RobotState, u: FloatArray, dt_s: float
    ) -> VelocityCommand:
        v_body = np.array(state.body_velocity()) + np.asarray(u, dtype=float) * dt_s
        return VelocityCommand(float(v_body[0]), float(v_body[1]), 0.0)


def make_robot_model(name: str, limits: RobotLimits) -> RobotModel:
    """Build a robot model by name (``unicycle`` or ``holonomic``)."""
    if name == "unicycle":
        return UnicycleModel(limits)
    if name == "holonomic":
        return HolonomicModel(limits)
    raise ValueError(f"unknown robot model {name!r}; expected 'unicycle' or 'holonomic'")
