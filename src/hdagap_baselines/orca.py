"""ORCA (optimal reciprocal collision avoidance, van den Berg et al., ISRR 2011) via RVO2.

The robot is one ORCA agent whose preferred velocity points at the goal at full speed; each
confirmed track is an agent at its tracked position, moving at its tracked velocity, with its
tracked radius. RVO2 (the ``pyrvo`` binding) has no non-reactive agents: every agent takes half of
each avoidance. The crowd does not react to the robot, so the RVO2 simulator is rebuilt every
control step from the tracks (their positions and velocities re-set from the estimates, their
preferred velocity their tracked velocity), only the robot's new velocity is used, and what the
robot's half share leaves unresolved is seen again, against what the agents really did, at the
next step. This is the usual ORCA crowd-navigation baseline (CrowdNav's ``orca`` policy).

RVO2 computes in float32, so the problem is posed in a frame centred on the robot: relative
positions of a few tenths of a metre keep their precision wherever the field lies.

Radii: the robot's ORCA radius is its footprint (the scenario's collision distance minus the
agent radius; 0 for the paper's point robot) plus a safety margin, and each track keeps its
tracked radius, so ORCA's combined radius is the collision distance plus the margin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyrvo

from hdagap_msgs_py.types import FloatArray

_VIOLATION_TOL = 1e-4
"""A new velocity more than this fraction of the speed limit outside an ORCA half-plane counts
as infeasible (RVO2 then minimised the largest violation; float32 leaves ~1e-7 of noise)."""


@dataclass(frozen=True)
class ORCAParams:
    """Parameters of the ORCA peer.

    Attributes:
        time_horizon_s: ORCA's ``tau``: velocities are safe for this long against the agents
            moving at their tracked velocities.
        neighbor_dist_m: agents farther than this from the robot are ignored (centre distance).
        max_neighbors: at most this many nearest agents are considered.
        robot_radius_m: the robot's footprint radius (collision distance minus agent radius).
        safety_margin_m: added to the robot's radius: ORCA keeps this clearance on top.
    """

    time_horizon_s: float = 2.0
    neighbor_dist_m: float = 0.4
    max_neighbors: int = 64
    robot_radius_m: float = 0.0
    safety_margin_m: float = 0.02

    def __post_init__(self) -> None:
        if (
            self.time_horizon_s <= 0
            or self.neighbor_dist_m <= 0
            or self.max_neighbors < 1
            or self.robot_radius_m < 0
            or self.safety_margin_m < 0
        ):
            raise ValueError(f"invalid ORCA parameters: {self}")


@dataclass(frozen=True)
class ORCAResult:
    """One ORCA step.

    Attributes:
        velocity: the robot's new (holonomic) velocity in ``odom``, m/s.
        n_neighbors: agents ORCA took into account.
        infeasible: no velocity satisfied every ORCA half-plane; RVO2 returned the one that
            minimises the largest violation.
    """

    velocity: FloatArray
    n_neighbors: int
    infeasible: bool


def preferred_velocity(
    position_m: FloatArray, goal_xy_m: FloatArray, v_max_mps: float, dt_s: float
) -> FloatArray:
    """Straight at the goal at full speed, slowing so as to stop on it rather than overshoot."""
    to_goal = np.asarray(goal_xy_m, dtype=float) - np.asarray(position_m, dtype=float)
    dist = float(np.hypot(to_goal[0], to_goal[1]))
    if dist == 0.0:
        return np.zeros(2)
    return to_goal * (min(v_max_mps, dist / dt_s) / dist)


def orca_velocity(
    position_m: FloatArray,
    velocity_mps: FloatArray,
    pref_velocity_mps: FloatArray,
    tracks: np.ndarray,
    v_max_mps: float,
    dt_s: float,
    params: ORCAParams,
) -> ORCAResult:
    """The robot's ORCA velocity among the tracked agents (non-reactive, see the module doc).

    Args:
        position_m: robot position in ``odom`` (odometry), m.
        velocity_mps: robot velocity in ``odom`` (odometry), m/s.
        pref_velocity_mps: where the robot wants to go (e.g. :func:`preferred_velocity`), m/s.
        tracks: confirmed tracks (``TRACK_DTYPE``): x, y, vx, vy and radius are used.
        v_max_mps: the robot's speed limit (ORCA's maximum speed, a disc).
        dt_s: control period, s (ORCA's time step when already inside a combined radius).
        params: ORCA parameters.

    Returns:
        The new velocity and what ORCA did.
    """
    if v_max_mps <= 0 or dt_s <= 0:
        raise ValueError(f"v_max_mps and dt_s must be > 0, got {v_max_mps}, {dt_s}")
    origin = np.asarray(position_m, dtype=float)
    radius = params.robot_radius_m + params.safety_margin_m
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(dt_s)
    robot = sim.add_agent(
        (0.0, 0.0),
        params.neighbor_dist_m + float(np.max(tracks["radius"], initial=0.0)),
        params.max_neighbors,
        params.time_horizon_s,
        params.time_horizon_s,
        radius,
        v_max_mps,
        tuple(map(float, velocity_mps)),
    )
    sim.set_agent_pref_velocity(robot, tuple(map(float, pref_velocity_mps)))
    for track in tracks:
        velocity = (float(track["vx"]), float(track["vy"]))
        # No neighbours of their own: the agents' ORCA is never used, only their state is.
        agent = sim.add_agent(
            (float(track["x"] - origin[0]), float(track["y"] - origin[1])),
            0.0,
            0,
            params.time_horizon_s,
            params.time_horizon_s,
            float(track["radius"]),
            float(np.hypot(*velocity)),
            velocity,
        )
        sim.set_agent_pref_velocity(agent, velocity)
    sim.do_step()
    new = np.array(sim.get_agent_velocity(robot).to_tuple(), dtype=float)
    infeasible = False
    for k in range(sim.get_agent_num_orca_lines(robot)):
        (dx, dy), (px, py) = sim.get_agent_orca_line(robot, k)
        # RVO2's half-plane test: the velocity must lie left of (or on) each line.
        if dx * (py - new[1]) - dy * (px - new[0]) > _VIOLATION_TOL * v_max_mps:
            infeasible = True
            break
    return ORCAResult(new, sim.get_agent_num_agent_neighbors(robot), infeasible)
