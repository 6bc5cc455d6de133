"""One in-process episode: the simulator and the navigation stack in lockstep."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from hdagap_bringup import oracle
from hdagap_bringup.failures import FailureWindow
from hdagap_bringup.peers import PeerParams, PeerStack
from hdagap_bringup.stack import NavigationStack, StackParams
from hdagap_sim.scenarios import Scenario
from hdagap_sim.world import CrowdWorld


@dataclass
class EpisodeResult:
    """Outcome and measurements of one episode (ground truth used for evaluation only).

    ``hit_agent_id`` is the agent a collision hit (for a recorded crowd, the person's id in the
    recording); ``recording_start_s`` where in the recording a recorded crowd's episode began.
    """

    seed: int
    outcome: str
    steps: int
    time_s: float
    min_clearance_m: float
    timings_s: dict[str, list[float]] = field(repr=False)
    counters: dict[str, int]
    failure_mode: str | None = None
    hit_agent_id: int | None = None
    recording_start_s: float | None = None
    robot_xy_m: np.ndarray | None = field(default=None, repr=False)
    agents_xy_m: list[np.ndarray] | None = field(default=None, repr=False)

    def summary(self) -> dict[str, object]:
        """JSON-ready summary without the bulky per-step data."""
        d = asdict(self)
        for key in ("timings_s", "robot_xy_m", "agents_xy_m"):
            d.pop(key)
        return d


def episode_seed(seed: int, index: int) -> int:
    """Seed of episode ``index`` of a run seeded ``seed``: independent of workers and order."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def run_episode(
    scenario: Scenario,
    seed: int,
    params: StackParams | PeerParams,
    *,
    keep_trace: bool = False,
    oracle_tracks: str = "none",
) -> EpisodeResult:
    """Run one episode to success, collision or timeout (hdagap's stack, or a peer's).

    ``oracle_tracks`` other than ``"none"`` hands the policy ground-truth tracks instead of its
    tracker's (an evaluation-only ablation, :mod:`hdagap_bringup.oracle`).
    """
    world = CrowdWorld(scenario, seed)
    model = scenario.make_robot_model()
    stack: NavigationStack | PeerStack
    if isinstance(params, PeerParams):
        stack = PeerStack(params, model, world.goal_xy_m, scenario.dt_s)
    else:
        stack = NavigationStack(params, model, world.goal_xy_m, scenario.dt_s)
    oracle.install(stack, world, oracle_tracks, scenario.agent_radius_m)
    robot_xy = [world.robot.position]
    agents_xy = [world.agent_xy_m.copy()] if keep_trace else None
    window = FailureWindow.for_scenario(scenario)
    while world.outcome == "running":
        cmd = stack.step(world.scan(), world.odometry())
        world.step(cmd)
        window.add_world(world, np.column_stack([stack.tracks["x"], stack.tracks["y"]]))
        robot_xy.append(world.robot.position)
        if agents_xy is not None:
            agents_xy.append(world.agent_xy_m.copy())
    counters = dict(stack.counters.values)
    if stack.safety is not None:
        for name, value in stack.safety.counters.values.items():
            counters[f"safety_{name}"] = value
    for name, value in stack.tracker.counters.values.items():
        counters[f"tracker_{name}"] = value
    return EpisodeResult(
        seed=seed,
        outcome=world.outcome,
        steps=world.step_index,
        time_s=world.time_s,
        min_clearance_m=world.min_clearance_m,
        timings_s=stack.timings_s,
        counters=counters,
        failure_mode=window.classify(world.outcome),
        hit_agent_id=window.hit_agent_id(world.outcome),
        recording_start_s=world.recording_start_s,
        robot_xy_m=np.array(robot_xy) if keep_trace else None,
        agents_xy_m=agents_xy,
    )
