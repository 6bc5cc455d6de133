"""Scenario presets as data.

The ``paper-*`` presets reproduce section IV of the paper as pinned by the authors' code (see
PAPER.md): a 2 x 2 m field, agents of radius 0.05 m whose velocity components are each uniform in
``+-[speed_min, speed_max]`` m/s, a robot starting at rest at (0, -1) heading north (+y) towards
the goal box around (0.35, 0.95), a 360 degree lidar of range 0.2 m with N(0, 0.01^2) range noise,
steps of 0.1 s, a collision when the robot point comes within 0.05 m of an agent centre, and a
timeout after 3500 steps.

Robot limits of the unicycle (the paper gives only the speed range [0, 0.02] m/s): acceleration
0.1 m/s^2 (full speed to rest in 0.2 s, two steps) and yaw rate 2 rad/s (a quarter turn in
0.8 s). The holonomic model uses the authors' per-axis limits: |v| <= 0.02 m/s and a velocity change
of at most 0.04 m/s per 0.1 s step, i.e. 0.4 m/s^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from hdagap_msgs_py.kinematics import RobotLimits, RobotModel, make_robot_model
from hdagap_msgs_py.validation import (
    INCREASING_PAIR,
    NON_NEGATIVE,
    POSITIVE,
    Bound,
    at_least,
    in_range,
    one_of,
    require,
)


@dataclass(frozen=True)
class Scenario:
    """Everything that defines an episode family, in SI units."""

    name: str
    n_agents: int
    dt_s: float = 0.1
    max_steps: int = 3500
    # World
    field_x_m: tuple[float, float] = (-0.95, 0.95)
    field_y_m: tuple[float, float] = (-0.925, 1.0)
    start_xy_m: tuple[float, float] = (0.0, -1.0)
    start_yaw_rad: float = math.pi / 2
    goal_box_x_m: tuple[float, float] = (0.3, 0.4)
    goal_box_y_m: tuple[float, float] = (0.9, 1.0)
    # Agents
    agent_radius_m: float = 0.05
    speed_min_mps: float = 0.005
    speed_max_mps: float = 0.02
    spawn_clearance_start_m: float = 0.2
    respawn_clearance_robot_m: float = 0.25
    collision_distance_m: float = 0.05
    # Sensor
    sensor_range_m: float = 0.2
    range_noise_sigma_m: float = 0.01
    n_beams: int = 360
    fov_rad: float = 2 * math.pi
    # Robot
    robot_model: str = "unicycle"
    v_max_mps: float = 0.02
    accel_max_mps2: float = 0.1
    yaw_rate_max_radps: float = 2.0

    def __post_init__(self) -> None:
        require(
            self,
            f"scenario {self.name!r}",
            n_agents=NON_NEGATIVE,
            dt_s=POSITIVE,
            max_steps=POSITIVE,
            agent_radius_m=POSITIVE,
            speed_min_mps=in_range(0.0, self.speed_max_mps),
            speed_max_mps=at_least(self.speed_min_mps, "speed_min_mps"),
            collision_distance_m=NON_NEGATIVE,
            sensor_range_m=POSITIVE,
            range_noise_sigma_m=NON_NEGATIVE,
            n_beams=at_least(3),
            fov_rad=Bound("in (0, 2 pi]", lambda v: 0 < v <= 2 * math.pi + 1e-9),
            robot_model=one_of("unicycle", "holonomic"),
            v_max_mps=POSITIVE,
            accel_max_mps2=POSITIVE,
            yaw_rate_max_radps=NON_NEGATIVE,
            field_x_m=INCREASING_PAIR,
            field_y_m=INCREASING_PAIR,
            goal_box_x_m=INCREASING_PAIR,
            goal_box_y_m=INCREASING_PAIR,
        )

    @property
    def goal_xy_m(self) -> tuple[float, float]:
        """Centre of the goal box: the planner's target."""
        return (
            0.5 * (self.goal_box_x_m[0] + self.goal_box_x_m[1]),
            0.5 * (self.goal_box_y_m[0] + self.goal_box_y_m[1]),
        )

    def in_goal(self, x_m: float, y_m: float) -> bool:
        return (
            self.goal_box_x_m[0] <= x_m <= self.goal_box_x_m[1]
            and self.goal_box_y_m[0] <= y_m <= self.goal_box_y_m[1]
        )

    @property
    def robot_limits(self) -> RobotLimits:
        return RobotLimits(self.v_max_mps, self.accel_max_mps2, self.yaw_rate_max_radps)

    def make_robot_model(self) -> RobotModel:
        return make_robot_model(self.robot_model, self.robot_limits)

    def with_overrides(self, **overrides: Any) -> Scenario:
        """Return a copy with some fields replaced (``None`` values are ignored)."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"unknown scenario parameter(s): {', '.join(unknown)}")
        changes = {k: v for k, v in overrides.items() if v is not None}
        if changes.get("robot_model") == "holonomic" and self.robot_model != "holonomic":
            changes.setdefault("accel_max_mps2", 0.4)
        return replace(self, **changes)


SCENARIOS: dict[str, Scenario] = {
    "paper-20": Scenario(name="paper-20", n_agents=20),
    "paper-50": Scenario(name="paper-50", n_agents=50),
    "paper-50-holonomic": Scenario(
        name="paper-50-holonomic", n_agents=50, robot_model="holonomic", accel_max_mps2=0.4
    ),
}


def get_scenario(name: str, **overrides: Any) -> Scenario:
    """Look up a preset by name and apply overrides."""
    try:
        base = SCENARIOS[name]
    except KeyError:
        raise ValueError(
            f"unknown scenario {name!r}; known: {', '.join(sorted(SCENARIOS))}"
        ) from None
    return base.with_overrides(**overrides)
