"""Why an episode failed: the last seconds of a collision or timeout, classified.

Evaluation only: this module reads the simulator's ground truth next to the tracks the stack
had, after the fact, and never feeds anything back into the stack.

Categories (checked in this order, the first that applies wins):

``tracking_miss``
    The agent that was hit was within sensor range but no track stood for it (within one agent
    radius and nearer to it than to any other agent) for at least half of the last two seconds:
    perception failed, not planning. Two agents merged into one blob count here, and so does a
    track confirmed too late.
``converging_trap``
    At least two agents closed in on the robot from directions at least 90° apart in the last
    second: no single evasive direction stayed open.
``overtaking_agent``
    The agent that was hit came from behind (bearing more than 90° off the robot's heading one
    second before) and faster than the robot can drive away.
``blocked``
    (timeouts) agents stayed within sensor range of the robot for most of the last seconds while
    it made little progress.
``other``
    Anything else.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hdagap_msgs_py.types import FloatArray, RobotState

if TYPE_CHECKING:
    from hdagap_sim.scenarios import Scenario
    from hdagap_sim.world import CrowdWorld

FAILURE_MODES = (
    "tracking_miss",
    "converging_trap",
    "overtaking_agent",
    "blocked",
    "other",
)


@dataclass(frozen=True)
class StepRecord:
    """What happened at one control step, for the classifier.

    Attributes:
        robot: the robot's true state after the step.
        agents_xy_m: true agent centres (n, 2).
        agents_vel_mps: true agent velocities (n, 2).
        agent_ids: their identities (n,); a respawned agent has a new one.
        tracks_xy_m: centres of the tracks the stack used at this step (m, 2).
    """

    robot: RobotState
    agents_xy_m: FloatArray
    agents_vel_mps: FloatArray
    agent_ids: np.ndarray
    tracks_xy_m: FloatArray

    @classmethod
    def of_world(cls, world: CrowdWorld, tracks_xy_m: FloatArray) -> StepRecord:
        """``world`` as a step left it, with the centres of the tracks the stack used for that
        step ((m, 2))."""
        return cls(
            robot=world.robot,
            agents_xy_m=world.agent_xy_m.copy(),
            agents_vel_mps=world.agent_vel_mps.copy(),
            agent_ids=world.agent_ids.copy(),
            tracks_xy_m=np.asarray(tracks_xy_m, dtype=float).reshape(-1, 2),
        )

    def index_of(self, agent_id: int) -> int | None:
        """Row of the agent with ``agent_id`` at this step, or ``None`` if it did not exist."""
        rows = np.flatnonzero(self.agent_ids == agent_id)
        return int(rows[0]) if len(rows) else None


@dataclass(frozen=True)
class ClassifierParams:
    """Thresholds of the classifier, in the scenario's units.

    Attributes:
        dt_s: control period, s.
        sensor_range_m: lidar range, m.
        agent_radius_m: agent radius, m (a track within this of an agent's centre "has" it).
        v_max_mps: robot speed limit, m/s.
        window_s: how far back the classifier looks, s.
        miss_window_s: over how much of that a hit agent without a track counts as missed, s.
    """

    dt_s: float
    sensor_range_m: float
    agent_radius_m: float
    v_max_mps: float
    window_s: float = 3.0
    miss_window_s: float = 2.0

    @classmethod
    def for_scenario(cls, scenario: Scenario) -> ClassifierParams:
        """The classifier's thresholds in ``scenario``'s units."""
        return cls(
            dt_s=scenario.dt_s,
            sensor_range_m=scenario.sensor_range_m,
            agent_radius_m=scenario.agent_radius_m,
            v_max_mps=scenario.v_max_mps,
        )

    @property
    def window_steps(self) -> int:
        return max(2, round(self.window_s / self.dt_s))

    @property
    def miss_window_steps(self) -> int:
        return max(1, round(self.miss_window_s / self.dt_s))

    @property
    def one_second_steps(self) -> int:
        return max(1, round(1.0 / self.dt_s))


class FailureWindow:
    """The last ``window_s`` of an episode, kept as it runs (a bounded deque)."""

    def __init__(self, params: ClassifierParams) -> None:
        self.params = params
        self.steps: deque[StepRecord] = deque(maxlen=params.window_steps)

    @classmethod
    def for_scenario(cls, scenario: Scenario) -> FailureWindow:
        """A window with the classifier's thresholds in ``scenario``'s units."""
        return cls(ClassifierParams.for_scenario(scenario))

    def add(self, record: StepRecord) -> None:
        self.steps.append(record)

    def add_world(self, world: CrowdWorld, tracks_xy_m: FloatArray) -> None:
        """Record ``world`` as a step left it, with the tracks the stack used for that step."""
        self.add(StepRecord.of_world(world, tracks_xy_m))

    def hit_agent_id(self, outcome: str) -> int | None:
        """The agent a collision hit (:func:`hit_agent_id`); ``None`` for any other outcome."""
        if outcome != "collision" or not self.steps:
            return None
        return hit_agent_id(self.steps[-1])

    def classify(self, outcome: str) -> str | None:
        """The failure mode of an episode that ended with ``outcome`` (``None`` on success)."""
        if outcome == "success" or not self.steps:
            return None
        if outcome == "collision":
            return classify_collision(list(self.steps), self.params)
        return classify_timeout(list(self.steps), self.params)


def _bearing_off_heading(robot: RobotState, xy: FloatArray) -> FloatArray:
    """Absolute angle between the robot's heading and the direction to each point, rad."""
    rel = np.atleast_2d(xy) - robot.position
    bearing = np.arctan2(rel[:, 1], rel[:, 0]) - robot.yaw_rad
    return np.abs(np.angle(np.exp(1j * bearing)))


def _closing_directions(steps: list[StepRecord], params: ClassifierParams) -> FloatArray:
    """Directions (rad, world frame) from which agents closed in to within sensor range over
    the last second: one per agent that got nearer and ended within half the range."""
    last, earlier = steps[-1], steps[max(0, len(steps) - 1 - params.one_second_steps)]
    directions = []
    for row, agent_id in enumerate(last.agent_ids):
        then = earlier.index_of(int(agent_id))
        if then is None:
            continue
        rel = last.agents_xy_m[row] - last.robot.position
        d_now = float(np.linalg.norm(rel))
        d_then = float(np.linalg.norm(earlier.agents_xy_m[then] - earlier.robot.position))
        if d_now < 0.5 * params.sensor_range_m and d_now < d_then:
            directions.append(np.arctan2(rel[1], rel[0]))
    return np.asarray(directions)


def _max_angular_spread(directions: FloatArray) -> float:
    """Largest angle between any two directions, rad (0 for fewer than two)."""
    if len(directions) < 2:
        return 0.0
    diff = np.angle(np.exp(1j * (directions[:, None] - directions[None, :])))
    return float(np.max(np.abs(diff)))


def _is_tracked(step: StepRecord, row: int, radius_m: float) -> bool:
    """Whether some track stands for agent ``row``: it is within ``radius_m`` of the agent and
    nearer to it than to any other agent (one blob fitted over two agents stands for one)."""
    if len(step.tracks_xy_m) == 0:
        return False
    gaps = np.linalg.norm(step.tracks_xy_m[:, None, :] - step.agents_xy_m[None, :, :], axis=-1)
    mine = (np.argmin(gaps, axis=1) == row) & (gaps[:, row] <= radius_m)
    return bool(np.any(mine))


def hit_agent_id(last: StepRecord) -> int | None:
    """Identity of the agent nearest the robot at ``last`` (at a collision: the one hit), or
    ``None`` with no agents."""
    if len(last.agent_ids) == 0:
        return None
    distances = np.linalg.norm(last.agents_xy_m - last.robot.position, axis=1)
    return int(last.agent_ids[np.argmin(distances)])


def classify_collision(steps: list[StepRecord], params: ClassifierParams) -> str:
    """Failure mode of a collision; ``steps`` ends with the colliding step."""
    hit_id = hit_agent_id(steps[-1])
    if hit_id is None:
        return "other"

    seen = missed = 0
    for s in steps[-params.miss_window_steps :]:
        row = s.index_of(hit_id)
        if row is None:
            continue
        agent = s.agents_xy_m[row]
        if np.linalg.norm(agent - s.robot.position) > params.sensor_range_m:
            continue
        seen += 1
        if not _is_tracked(s, row, params.agent_radius_m):
            missed += 1
    if seen and missed >= 0.5 * seen:
        return "tracking_miss"

    if _max_angular_spread(_closing_directions(steps, params)) >= 0.5 * np.pi:
        return "converging_trap"

    before = steps[max(0, len(steps) - 1 - params.one_second_steps)]
    row = before.index_of(hit_id)
    if row is not None:
        from_behind = _bearing_off_heading(before.robot, before.agents_xy_m[row])[0] > 0.5 * np.pi
        faster = np.linalg.norm(before.agents_vel_mps[row]) > params.v_max_mps
        if from_behind and faster:
            return "overtaking_agent"
    return "other"


def of_recorded_crowd(records: Sequence[Mapping[str, Any]]) -> bool:
    """Whether per-episode records are a recorded crowd's: there are some, and each names where
    in the recording it began (``recording_start_s``; records from before that field existed
    do not)."""
    return bool(records) and all(e.get("recording_start_s") is not None for e in records)


def people_hit(episodes: Iterable[Mapping[str, Any]]) -> dict[str, int] | None:
    """Recorded crowds: the number of collisions with each person, most hit first.

    ``episodes`` are per-episode records (``outcome``, ``hit_agent_id``, ``recording_start_s``).
    Episodes of a recorded crowd replay overlapping stretches of one recording, so one hard
    encounter can fail many of them: counted by person, the collisions say how many distinct
    encounters fail. Keys are the person ids of the recording (as strings, for JSON). ``None``
    for a random crowd, whose agent ids mean nothing across episodes, and for records from
    before these fields existed.
    """
    records = list(episodes)
    if not of_recorded_crowd(records):
        return None
    counts = Counter(
        int(e["hit_agent_id"])
        for e in records
        if e["outcome"] == "collision" and e.get("hit_agent_id") is not None
    )
    return {str(person): n for person, n in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))}


def format_people_hit(counts: Mapping[str, int]) -> str:
    """``"189 (6), 281 (4), 47"``: the people hit, with the count where above one."""
    return ", ".join(f"{p} ({n})" if n > 1 else p for p, n in counts.items()) or "none"


def classify_timeout(steps: list[StepRecord], params: ClassifierParams) -> str:
    """Failure mode of a timeout: ``blocked`` by nearby agents, else ``other``."""
    progress_m = float(np.linalg.norm(steps[-1].robot.position - steps[0].robot.position))
    crowded = np.mean(
        [
            len(s.agents_xy_m) > 0
            and float(np.min(np.linalg.norm(s.agents_xy_m - s.robot.position, axis=1)))
            < params.sensor_range_m
            for s in steps
        ]
    )
    duration_s = len(steps) * params.dt_s
    if crowded >= 0.5 and progress_m < 0.5 * params.v_max_mps * duration_s:
        return "blocked"
    return "other"
