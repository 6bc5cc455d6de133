"""Scenario presets as data.

The ``paper-*`` presets reproduce section IV of the paper as pinned by the authors' code (see
PAPER.md): a 2 x 2 m field, agents of radius 0.05 m whose velocity components are each uniform in
``+-[speed_min, speed_max]`` m/s, a robot starting at rest at (0, -1) heading north (+y) towards
the goal box around (0.35, 0.95), a 360 degree lidar of range 0.2 m with N(0, 0.01^2) range noise,
steps of 0.1 s, a collision when the robot point comes within 0.05 m of an agent centre, and a
timeout after 3500 steps.

The ``eth`` and ``hotel`` presets replay real pedestrians (:mod:`hdagap_sim.recorded`) around a
human-scale robot; see :data:`SCENARIOS` and the README's "Real crowds" section for the choices.
Each scenario names the stack-parameter profile (``stack_profile``) its robot runs with
(:meth:`hdagap_bringup.stack.StackParams.for_scenario`): what a robot of that size, speed and
sensor would be configured with, never the crowd's ground truth.

Robot limits of the unicycle (the paper gives only the speed range [0, 0.02] m/s): acceleration
0.1 m/s^2 (full speed to rest in 0.2 s, two steps) and yaw rate 2 rad/s (a quarter turn in
0.8 s). The holonomic model uses the authors' per-axis limits: |v| <= 0.02 m/s and a velocity change
of at most 0.04 m/s per 0.1 s step, i.e. 0.4 m/s^2, on each axis of ``base_link``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from hdagap_msgs_py.kinematics import RobotLimits, RobotModel, make_robot_model
from hdagap_msgs_py.validation import (
    INCREASING_PAIR,
    NON_NEGATIVE,
    NON_POSITIVE,
    POSITIVE,
    Bound,
    at_least,
    in_range,
    one_of,
    require,
)
from hdagap_sim.recorded import SEQUENCES

STACK_PROFILE_NAMES = ("paper", "human")
"""Stack-parameter profiles: ``paper`` (the paper's 2 m field) and ``human`` (a human-scale robot
among people); defined in :data:`hdagap_bringup.stack.STACK_PROFILES`."""


class GoalBox:
    """The goal box of a dataclass with ``goal_box_x_m`` and ``goal_box_y_m`` intervals (m)."""

    goal_box_x_m: tuple[float, float]
    goal_box_y_m: tuple[float, float]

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


@dataclass(frozen=True)
class Scenario(GoalBox):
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
    # Agents: "random" (the paper's crowd) or a recorded sequence of hdagap_sim.recorded
    crowd: str = "random"
    agent_radius_m: float = 0.05
    speed_min_mps: float = 0.005
    speed_max_mps: float = 0.02
    spawn_clearance_start_m: float = 0.2
    respawn_clearance_robot_m: float = 0.25
    collision_distance_m: float = 0.05
    # Recorded crowds: each episode draws its start time (on the dt grid) such that no person
    # comes within spawn_clearance_start_m of the start during the first start_clear_s and no
    # person's recording begins within appear_clearance_m of the straight crossing during the
    # first appear_window_s (they would materialise next to the robot), and, with
    # mirror_crossing, whether it runs from the goal to the start instead. A person whose
    # recording begins within walk_in_clearance_m of the crossing walks in from that distance
    # instead (for at most walk_in_max_s; hdagap_sim.recorded.WalkIn), so that people do not
    # materialise next to the crossing.
    start_clear_s: float = 0.0
    appear_clearance_m: float = 0.0
    appear_window_s: float = 0.0
    mirror_crossing: bool = False
    walk_in_clearance_m: float = 0.0
    walk_in_max_s: float = 0.0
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
    # Unicycle reversing: 0 is forward only (the paper's robot)
    v_min_mps: float = 0.0
    # Stack parameters of this robot (hdagap_bringup.stack.STACK_PROFILES)
    stack_profile: str = "paper"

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
            crowd=one_of("random", *SEQUENCES),
            start_clear_s=NON_NEGATIVE,
            appear_clearance_m=NON_NEGATIVE,
            appear_window_s=NON_NEGATIVE,
            walk_in_clearance_m=NON_NEGATIVE,
            walk_in_max_s=NON_NEGATIVE,
            stack_profile=one_of(*STACK_PROFILE_NAMES),
            v_max_mps=POSITIVE,
            accel_max_mps2=POSITIVE,
            yaw_rate_max_radps=NON_NEGATIVE,
            v_min_mps=NON_POSITIVE,
            field_x_m=INCREASING_PAIR,
            field_y_m=INCREASING_PAIR,
            goal_box_x_m=INCREASING_PAIR,
            goal_box_y_m=INCREASING_PAIR,
        )

    @property
    def robot_limits(self) -> RobotLimits:
        return RobotLimits(
            self.v_max_mps, self.accel_max_mps2, self.yaw_rate_max_radps, self.v_min_mps
        )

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


def _recorded(name: str, start: tuple[float, float], goal: tuple[float, float]) -> Scenario:
    """A human-scale robot crossing a recorded crowd from ``start`` to ``goal`` (or back).

    People are 0.3 m discs; the robot is a 0.2 m disc, so a collision is a centre distance
    below 0.5 m. The robot: unicycle, 1.0 m/s forward and 0.5 m/s backward (as many
    differential-drive robots of this size can), 1.0 m/s^2, 2 rad/s; lidar of 360 beams, 8 m
    range, N(0, 0.02^2) range noise. The goal is a 1 m square around the goal point; the
    timeout of 60 s is six times the crossing at full speed.
    """
    half = 0.5
    return Scenario(
        name=name,
        n_agents=0,
        max_steps=600,
        crowd=name,
        start_xy_m=start,
        start_yaw_rad=math.atan2(goal[1] - start[1], goal[0] - start[0]),
        goal_box_x_m=(goal[0] - half, goal[0] + half),
        goal_box_y_m=(goal[1] - half, goal[1] + half),
        agent_radius_m=0.3,
        collision_distance_m=0.5,
        spawn_clearance_start_m=1.5,
        start_clear_s=2.0,
        appear_clearance_m=1.0,
        appear_window_s=20.0,
        mirror_crossing=True,
        walk_in_clearance_m=5.0,
        walk_in_max_s=10.0,
        sensor_range_m=8.0,
        range_noise_sigma_m=0.02,
        v_max_mps=1.0,
        v_min_mps=-0.5,
        accel_max_mps2=1.0,
        yaw_rate_max_radps=2.0,
        stack_profile="human",
    )


SCENARIOS: dict[str, Scenario] = {
    "paper-20": Scenario(name="paper-20", n_agents=20),
    "paper-50": Scenario(name="paper-50", n_agents=50),
    "paper-100": Scenario(name="paper-100", n_agents=100),
    "paper-50-holonomic": Scenario(
        name="paper-50-holonomic", n_agents=50, robot_model="holonomic", accel_max_mps2=0.4
    ),
    # ETH: people walk mostly along x through a band y in [3, 9]; the crossing runs across it
    # (along y) at x = 7.5, where the band is densest. 10 m.
    "eth": _recorded("eth", start=(7.5, 1.0), goal=(7.5, 11.0)),
    # Hotel: people walk mostly along y on a pavement x in [-2, 4]; the crossing runs across it
    # (along x) at y = -0.5, where it is densest. 7.8 m.
    "hotel": _recorded("hotel", start=(-3.2, -0.5), goal=(4.6, -0.5)),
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
