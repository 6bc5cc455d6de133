"""The crowd world: ground-truth agents, the robot, its lidar, and the episode outcome.

Agents move at constant velocity, pass through each other and ignore the robot; one whose centre
leaves the field is replaced by a fresh random agent (new id) away from the robot. Collisions are
checked continuously: within a step robot and agents both move linearly, so the closest approach
of each relative segment is exact and a fast pass-through cannot slip between two samples.

Randomness comes from two independent streams spawned from the seed: one for agents (initial
crowd and respawns), one for sensor noise. The crowd therefore depends only on the seed and the
robot's motion, never on how many scans were taken.

A recorded crowd (``scenario.crowd`` names a sequence of :mod:`hdagap_sim.recorded`) replaces the
random agents by the people of the recording, replayed from a start time the agent stream draws
(with, if ``mirror_crossing``, the direction of the crossing): people appear and leave as they
did, never react to the robot, and move in straight segments between the grid samples, so the
same continuous collision check holds. A person who appears within the collision distance counts
as a collision too.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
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
from hdagap_sim.recorded import ReplayGrid, WalkIn, replay_grid, segment_distance
from hdagap_sim.scenarios import GoalBox, Scenario

Outcome = Literal["running", "success", "collision", "timeout"]


_MAX_SAMPLING_ROUNDS = 1000


@dataclass(frozen=True)
class Crossing(GoalBox):
    """Where an episode starts and ends (``odom``): the scenario's, or mirrored.

    Attributes:
        start_xy_m: start position.
        start_yaw_rad: start heading.
        goal_box_x_m: goal box x interval.
        goal_box_y_m: goal box y interval.
        start_step: recorded crowds: grid step of the recording at time 0 (else 0).
        mirrored: the crossing runs from the scenario's goal to its start.
    """

    start_xy_m: tuple[float, float]
    start_yaw_rad: float
    goal_box_x_m: tuple[float, float]
    goal_box_y_m: tuple[float, float]
    start_step: int = 0
    mirrored: bool = False


def draw_crossing(scenario: Scenario, rng: np.random.Generator) -> Crossing:
    """The crossing of an episode of a recorded crowd: direction and start time.

    The mirror flag is drawn first, then start steps uniformly over those that leave the whole
    episode inside the recording, until one keeps every person at least
    ``spawn_clearance_start_m`` from the start throughout the first ``start_clear_s`` and has
    no person's replay begin within ``appear_clearance_m`` of the straight crossing during the
    first ``appear_window_s``.

    Raises:
        RuntimeError: no such start time in ``_MAX_SAMPLING_ROUNDS`` draws.
    """
    sc = scenario
    grid = replay_grid(sc.crowd, sc.dt_s, walk_in_of(sc))
    mirrored = bool(sc.mirror_crossing and rng.random() < 0.5)
    start = np.asarray(sc.start_xy_m, dtype=float)
    goal = np.asarray(sc.goal_xy_m, dtype=float)
    half = 0.5 * np.array(
        [sc.goal_box_x_m[1] - sc.goal_box_x_m[0], sc.goal_box_y_m[1] - sc.goal_box_y_m[0]]
    )
    if mirrored:
        start, goal = goal, start
    last_start = grid.n_steps - sc.max_steps - 1
    if last_start < 0:
        raise RuntimeError(f"recording {sc.crowd!r} is shorter than {sc.max_steps} steps")
    clear_steps = round(sc.start_clear_s / sc.dt_s)
    appear_steps = _appearances_near(grid, start, goal, sc.appear_clearance_m)
    window = round(sc.appear_window_s / sc.dt_s)
    for _ in range(_MAX_SAMPLING_ROUNDS):
        k0 = int(rng.integers(0, last_start + 1))
        appears = np.any((appear_steps >= k0) & (appear_steps <= k0 + window))
        clear = _start_is_clear(grid, k0, clear_steps, start, sc.spawn_clearance_start_m)
        if not appears and clear:
            return Crossing(
                start_xy_m=(float(start[0]), float(start[1])),
                start_yaw_rad=float(np.arctan2(*(goal - start)[::-1])),
                goal_box_x_m=(float(goal[0] - half[0]), float(goal[0] + half[0])),
                goal_box_y_m=(float(goal[1] - half[1]), float(goal[1] + half[1])),
                start_step=k0,
                mirrored=mirrored,
            )
    raise RuntimeError(f"no start time of {sc.crowd!r} keeps the start {start} clear")


def walk_in_of(scenario: Scenario) -> WalkIn | None:
    """The walk-in of a recorded crowd's people: toward the straight crossing (either way)."""
    if scenario.walk_in_clearance_m <= 0 or scenario.walk_in_max_s <= 0:
        return None
    return WalkIn(
        scenario.start_xy_m,
        scenario.goal_xy_m,
        scenario.walk_in_clearance_m,
        scenario.walk_in_max_s,
    )


def _appearances_near(
    grid: ReplayGrid, start: FloatArray, goal: FloatArray, clearance_m: float
) -> npt.NDArray[np.int64]:
    """Grid steps at which a person's replay begins within ``clearance_m`` of the segment."""
    if clearance_m <= 0:
        return np.zeros(0, dtype=np.int64)
    steps, xy = grid.first_rows()
    off = segment_distance(xy, (start[0], start[1]), (goal[0], goal[1]))
    return steps[off < clearance_m]


def _start_is_clear(
    grid: ReplayGrid, k0: int, clear_steps: int, start: FloatArray, clearance_m: float
) -> bool:
    for k in range(k0, k0 + clear_steps + 1):
        _, xy = grid.at(k)
        if len(xy) and np.hypot(*(xy - start).T).min() < clearance_m:
            return False
    return True


def episode_crossing(scenario: Scenario, seed: int) -> Crossing:
    """The crossing the world of ``(scenario, seed)`` runs (without building the world)."""
    if scenario.crowd == "random":
        sc = scenario
        return Crossing(sc.start_xy_m, sc.start_yaw_rad, sc.goal_box_x_m, sc.goal_box_y_m)
    agent_seq, _ = np.random.SeedSequence(seed).spawn(2)
    return draw_crossing(scenario, np.random.default_rng(agent_seq))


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
        self._grid: ReplayGrid | None = None
        if scenario.crowd == "random":
            self.crossing = Crossing(
                scenario.start_xy_m,
                scenario.start_yaw_rad,
                scenario.goal_box_x_m,
                scenario.goal_box_y_m,
            )
        else:
            self._grid = replay_grid(scenario.crowd, scenario.dt_s, walk_in_of(scenario))
            self.crossing = draw_crossing(scenario, self._agent_rng)

        self.robot = RobotState(
            x_m=self.crossing.start_xy_m[0],
            y_m=self.crossing.start_xy_m[1],
            yaw_rad=self.crossing.start_yaw_rad,
            vx_mps=0.0,
            vy_mps=0.0,
            stamp_s=0.0,
        )
        self.step_index = 0
        self.outcome: Outcome = "running"
        if self._grid is None:
            self.agent_xy_m, self.agent_vel_mps, self.agent_ids = self._new_agents(
                scenario.n_agents, self.robot.position, scenario.spawn_clearance_start_m
            )
        else:
            self.agent_ids, self.agent_xy_m, self.agent_vel_mps = self._recorded_people(0)
        initial_distances_m = np.hypot(*(self.agent_xy_m - self.robot.position).T)
        self.min_clearance_m = (
            float(initial_distances_m.min()) - scenario.collision_distance_m
            if len(initial_distances_m)
            else float("inf")
        )
        self.clearance_m = self.min_clearance_m

    @property
    def goal_xy_m(self) -> tuple[float, float]:
        """The goal of this episode (centre of its goal box)."""
        return self.crossing.goal_xy_m

    @property
    def recording_start_s(self) -> float | None:
        """Recorded crowds: the time in the recording (its own clock, s) at which this episode
        began; ``None`` for a random crowd. Episodes that overlap in it replay the same people."""
        if self._grid is None:
            return None
        return round(self._grid.start_s + self.crossing.start_step * self._grid.dt_s, 6)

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
        if self._grid is not None:
            return self._step_recorded(start_m, end_m)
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
        return self._finish_step()

    def _finish_step(self) -> Outcome:
        if self.crossing.in_goal(self.robot.x_m, self.robot.y_m):
            self.outcome = "success"
        elif self.step_index >= self.scenario.max_steps:
            self.outcome = "timeout"
        return self.outcome

    def _recorded_people(self, step: int) -> tuple[npt.NDArray[np.int64], FloatArray, FloatArray]:
        """Ids, positions and velocities of the people at episode step ``step``.

        The velocity is that of the segment to the next grid sample (zero for a person's last).
        """
        assert self._grid is not None
        k = self.crossing.start_step + step
        ids, xy = self._grid.at(k)
        next_ids, next_xy = self._grid.at(k + 1)
        vel = np.zeros_like(xy)
        stays = np.isin(ids, next_ids)
        vel[stays] = (next_xy[np.isin(next_ids, ids)] - xy[stays]) / self.scenario.dt_s
        return ids.copy(), xy.copy(), vel

    def _step_recorded(self, start_m: FloatArray, end_m: FloatArray) -> Outcome:
        """The recorded crowd's part of :meth:`step`: replay, collision check, outcome."""
        sc = self.scenario
        old_ids, old_xy = self.agent_ids, self.agent_xy_m
        ids, xy, vel = self._recorded_people(self.step_index)
        # Ids are sorted at every grid step, so the people present at both ends line up.
        stayed = np.isin(ids, old_ids)
        before = old_xy[np.isin(old_ids, ids)]
        closest_sq_m2 = np.concatenate(
            [
                _closest_approach_sq(start_m - before, (end_m - start_m) - (xy[stayed] - before)),
                np.sum((end_m - xy[~stayed]) ** 2, axis=1),
            ]
        )
        self.agent_ids, self.agent_xy_m, self.agent_vel_mps = ids, xy, vel
        if len(closest_sq_m2):
            step_clearance_m = float(np.sqrt(closest_sq_m2.min())) - sc.collision_distance_m
            self.min_clearance_m = min(self.min_clearance_m, step_clearance_m)
            if step_clearance_m < 0.0:
                self.outcome = "collision"
                return self.outcome
        return self._finish_step()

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
