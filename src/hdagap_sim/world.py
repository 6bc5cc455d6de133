"""The crowd world: ground-truth agents, the robot, its lidar, and the episode outcome.

Agents move at constant velocity, pass through each other and ignore the robot; one whose centre
leaves the field is replaced by a fresh random agent (new id) away from the robot. Collisions are
checked continuously: within a step robot and agents both move linearly, so the closest approach
of each relative segment is exact and a fast pass-through cannot slip between two samples.

Randomness comes from two independent streams spawned from the seed: one for agents (initial
crowd and respawns), one for sensor noise. The crowd therefore depends only on the seed and the
robot's motion, never on how many scans were taken.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from hdagap_msgs_py.types import (
    GROUND_TRUTH_DTYPE,
    FloatArray,
    LaserScanData,
    RobotState,
    VelocityCommand,
)
from hdagap_sim.lidar import cast_scan
from hdagap_sim.scenarios import Scenario

Outcome = Literal["running", "success", "collision", "timeout"]


_MAX_SAMPLING_ROUNDS = 1000


class CrowdWorld:
    """One episode of a scenario, advanced in fixed steps of ``scenario.dt_s``.

    Attributes:
        scenario: the scenario being simulated.
        robot: the robot's true state.
        agent_xy_m: agent centres (n, 2) in ``odom``.
        agent_vel_mps: agent velocities (n, 2) in ``odom``.
        agent_ids: agent identities (n,); a respawned agent gets an id never used before.
        step_index: number of steps taken.
        outcome: ``running`` until the first collision, arrival in the goal box, or the timeout.
        min_clearance_m: smallest robot-to-agent-centre distance so far (including within steps)
            minus ``scenario.collision_distance_m``; negative after a collision, ``inf`` with no
            agents.
        clearance_m: the same over the last step only (at the start: the initial clearance).
    """

    def __init__(self, scenario: Scenario, seed: int) -> None:
        """Create the world at time 0: robot at rest on the start pose, a random crowd.

        Args:
            scenario: what to simulate.
            seed: seeds both random streams (agents and sensor noise).
        """
        self.scenario = scenario
        agent_seq, sensor_seq = np.random.SeedSequence(seed).spawn(2)
        self._agent_rng = np.random.default_rng(agent_seq)
        self._sensor_rng = np.random.default_rng(sensor_seq)
        self._robot_model = scenario.make_robot_model()
        self._field_lo_m = np.array([scenario.field_x_m[0], scenario.field_y_m[0]])
        self._field_hi_m = np.array([scenario.field_x_m[1], scenario.field_y_m[1]])
        self._field_center_m = 0.5 * (self._field_lo_m + self._field_hi_m)
        self._field_half_size_m = 0.5 * (self._field_hi_m - self._field_lo_m)
        self._next_id = 0

        self.robot = RobotState(
            x_m=scenario.start_xy_m[0],
            y_m=scenario.start_xy_m[1],
            yaw_rad=scenario.start_yaw_rad,
            vx_mps=0.0,
            vy_mps=0.0,
            stamp_s=0.0,
        )
        self.step_index = 0
        self.outcome: Outcome = "running"
        self.agent_xy_m, self.agent_vel_mps, self.agent_ids = self._new_agents(
            scenario.n_agents, self.robot.position, scenario.spawn_clearance_start_m
        )
        initial_distances_m = np.hypot(*(self.agent_xy_m - self.robot.position).T)
        self.min_clearance_m = (
            float(initial_distances_m.min()) - scenario.collision_distance_m
            if len(initial_distances_m)
            else float("inf")
        )
        self.clearance_m = self.min_clearance_m

    @property
    def time_s(self) -> float:
        """Simulated time: ``step_index * dt_s`` (not accumulated, so it never drifts)."""
        return self.step_index * self.scenario.dt_s

    def odometry(self) -> RobotState:
        """The robot's own state, as a real robot's odometry reports it (exact here)."""
        return self.robot

    def scan(self) -> LaserScanData:
        """A noisy lidar scan of the agents from the robot's current pose, stamped ``time_s``."""
        sc = self.scenario
        return cast_scan(
            self.robot.position,
            self.robot.yaw_rad,
            self.agent_xy_m,
            sc.agent_radius_m,
            n_beams=sc.n_beams,
            range_max_m=sc.sensor_range_m,
            fov_rad=sc.fov_rad,
            noise_sigma_m=sc.range_noise_sigma_m,
            rng=self._sensor_rng,
            stamp_s=self.time_s,
        )

    def ground_truth(self) -> np.ndarray:
        """The agents as a :data:`GROUND_TRUTH_DTYPE` table (for evaluation and recording only)."""
        table = np.empty(len(self.agent_ids), dtype=GROUND_TRUTH_DTYPE)
        table["id"] = self.agent_ids
        table["x"] = self.agent_xy_m[:, 0]
        table["y"] = self.agent_xy_m[:, 1]
        table["vx"] = self.agent_vel_mps[:, 0]
        table["vy"] = self.agent_vel_mps[:, 1]
        table["radius"] = self.scenario.agent_radius_m
        return table

    def step(self, cmd: VelocityCommand) -> Outcome:
        """Advance one step: robot and agents move, then collision, respawn, goal and timeout.

        Args:
            cmd: the velocity command applied during this step.

        Returns:
            The outcome after the step.

        Raises:
            RuntimeError: if the episode has already ended.
        """
        if self.outcome != "running":
            raise RuntimeError(f"episode already ended ({self.outcome}) at step {self.step_index}")
        sc = self.scenario
        start_m = self.robot.position
        self.step_index += 1
        self.robot = replace(self._robot_model.step(self.robot, cmd, sc.dt_s), stamp_s=self.time_s)
        end_m = self.robot.position
        agent_step_m = sc.dt_s * self.agent_vel_mps
        closest_sq_m2 = _closest_approach_sq(
            start_m - self.agent_xy_m, (end_m - start_m) - agent_step_m
        )
        self.agent_xy_m = self.agent_xy_m + agent_step_m

        self.clearance_m = float("inf")
        if len(closest_sq_m2):
            step_clearance_m = float(np.sqrt(closest_sq_m2.min())) - sc.collision_distance_m
            self.clearance_m = step_clearance_m
            self.min_clearance_m = min(self.min_clearance_m, step_clearance_m)
            if step_clearance_m < 0.0:
                # The colliding agents are left in place (no respawn) so the final ground truth
                # shows what the robot hit.
                self.outcome = "collision"
                return self.outcome

        self._respawn_departed(end_m)
        if sc.in_goal(self.robot.x_m, self.robot.y_m):
            self.outcome = "success"
        elif self.step_index >= sc.max_steps:
            self.outcome = "timeout"
        return self.outcome

    def _respawn_departed(self, robot_xy_m: FloatArray) -> None:
        """Replace every agent whose centre has left the field by a new random one."""
        outside = np.abs(self.agent_xy_m - self._field_center_m) > self._field_half_size_m
        if not outside.any():
            return
        left = outside.any(axis=1)
        xy, vel, ids = self._new_agents(
            int(left.sum()), robot_xy_m, self.scenario.respawn_clearance_robot_m
        )
        self.agent_xy_m[left] = xy
        self.agent_vel_mps[left] = vel
        self.agent_ids[left] = ids

    def _new_agents(
        self, n: int, keep_away_xy_m: npt.ArrayLike, clearance_m: float
    ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64]]:
        """Draw ``n`` agents uniform in the field at least ``clearance_m`` from a point.

        Each velocity component is independently uniform in ``[speed_min, speed_max]`` with a
        random sign, as in the authors' code.

        Returns:
            Positions (n, 2), velocities (n, 2) and fresh ids (n,).

        Raises:
            RuntimeError: if the clearance leaves (almost) no room in the field.
        """
        sc = self.scenario
        rng = self._agent_rng
        keep_away = np.asarray(keep_away_xy_m, dtype=float)
        accepted = [np.empty((0, 2))]
        n_missing = n
        rounds = 0
        while n_missing > 0:
            if rounds == _MAX_SAMPLING_ROUNDS:
                raise RuntimeError(
                    f"cannot place {n} agents {clearance_m} m away from {keep_away} in the field"
                )
            rounds += 1
            candidates = rng.uniform(self._field_lo_m, self._field_hi_m, size=(n_missing, 2))
            ok = np.hypot(*(candidates - keep_away).T) >= clearance_m
            accepted.append(candidates[ok])
            n_missing -= int(ok.sum())
        xy = np.concatenate(accepted)
        speed = rng.uniform(sc.speed_min_mps, sc.speed_max_mps, size=(n, 2))
        sign = np.where(rng.random((n, 2)) < 0.5, -1.0, 1.0)
        ids = np.arange(self._next_id, self._next_id + n, dtype=np.int64)
        self._next_id += n
        return xy, speed * sign, ids


def _closest_approach_sq(rel_start_m: FloatArray, rel_motion_m: FloatArray) -> FloatArray:
    """Minimum of ``|r0 + s * dr|^2`` over ``s`` in [0, 1], row-wise.

    Squared, so that only the overall minimum needs a square root.

    Args:
        rel_start_m: robot minus agent position at the start of the step (n, 2).
        rel_motion_m: change of that relative position over the step (n, 2).

    Returns:
        (n,) squared closest distances during the step.
    """
    x0, y0 = rel_start_m.T
    dx, dy = rel_motion_m.T
    # With no relative motion the numerator is 0 as well, so s = 0 (any s would do).
    s = -(x0 * dx + y0 * dy) / np.maximum(dx * dx + dy * dy, np.finfo(float).tiny)
    s = np.minimum(np.maximum(s, 0.0), 1.0)
    cx = x0 + s * dx
    cy = y0 + s * dy
    return cx * cx + cy * cy
