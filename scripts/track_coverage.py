#!/usr/bin/env python
"""Which of the agents within reach does the robot hold a track for, by distance, and why not?

    python scripts/track_coverage.py --scenario paper-100 --episodes 4 --seed 99
    python scripts/track_coverage.py --scenario paper-100 --episodes 4 --seed 99 --params FILE

Evaluation only: runs the full stack in process (as ``bench --mode full`` does) for
``--episodes`` episodes of at most ``--max-steps`` steps. At every control step, each agent whose
nearest point lies within the lidar's range (what ``bench --oracle-tracks in_range`` would hand
the stack) is put in the first of these that applies:

``tracked``
    a confirmed track's centre lies within one agent radius of the agent's;
``detected``
    no confirmed track, but a detection of this scan does (a track not yet confirmed, or a
    detection the tracker gave to no track near the agent);
``seen``
    no detection, but at least one beam meets this agent first within the range (noise-free
    ray casting from the robot's true pose, as ``--oracle-tracks visible`` does): the detector
    dropped or merged what it saw;
``hidden``
    every beam towards it meets another agent first, or none meets it within the range.

Prints one Markdown row per band of the centre's distance from the robot. ``--params`` applies
ROS 2 parameter files over the stack's defaults as ``bench --params`` does.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hdagap_bringup.cli import bench_stack_params, episode_sampling_parser
from hdagap_bringup.episode import episode_seed
from hdagap_bringup.oracle import visible_agents
from hdagap_bringup.stack import NavigationStack
from hdagap_msgs_py.types import FloatArray, track_columns
from hdagap_sim.scenarios import SCENARIOS
from hdagap_sim.world import CrowdWorld

STATES = ("tracked", "detected", "seen", "hidden")


def within(points_xy: FloatArray, agents_xy: FloatArray, radius_m: float) -> np.ndarray:
    """(n,) whether some point lies within ``radius_m`` of each agent's centre."""
    if len(points_xy) == 0:
        return np.zeros(len(agents_xy), dtype=bool)
    return np.linalg.norm(agents_xy[:, None] - points_xy[None], axis=-1).min(axis=1) < radius_m


def samples(
    scenario_name: str, episodes: int, seed: int, max_steps: int, files: Sequence[Path] = ()
) -> np.ndarray:
    """One row per agent within reach and step: distance from the robot (m), state index."""
    scenario = SCENARIOS[scenario_name].with_overrides(max_steps=max_steps)
    params = bench_stack_params(scenario, "full", files)
    radius = scenario.agent_radius_m
    rows: list[np.ndarray] = []
    for index in range(episodes):
        world = CrowdWorld(scenario, episode_seed(seed, index))
        stack = NavigationStack(params, scenario.make_robot_model(), world.goal_xy_m, scenario.dt_s)
        while world.outcome == "running":
            scan, pose, odom = world.scan(), world.robot, world.odometry()
            agents = world.agent_xy_m.copy()
            command = stack.step(scan, odom)
            world.step(command)
            distance = np.hypot(*(agents - pose.position).T)
            reach = distance - radius < scan.range_max_m
            if not reach.any():
                continue
            agents, distance = agents[reach], distance[reach]
            state = np.full(len(agents), STATES.index("hidden"))
            state[visible_agents(scan, pose, agents, radius)] = STATES.index("seen")
            state[within(stack.tracking.last_detections_m, agents, radius)] = STATES.index(
                "detected"
            )
            tracks_xy, _ = track_columns(stack.tracks)
            state[within(tracks_xy, agents, radius)] = STATES.index("tracked")
            rows.append(np.column_stack([distance, state]))
    return np.concatenate(rows) if rows else np.empty((0, 2))


def table_row(label: str, s: np.ndarray) -> str:
    """One Markdown row: samples and the share of each state (%)."""
    shares = [100.0 * np.mean(s[:, 1] == k) for k in range(len(STATES))]
    return f"| {label} | {len(s)} | " + " | ".join(f"{x:.1f}" for x in shares) + " |"


def main() -> None:
    parser = episode_sampling_parser(__doc__, "paper-100", 4)
    parser.add_argument("--bands", type=int, default=5, help="distance bands (default 5)")
    args = parser.parse_args()
    scenario = SCENARIOS[args.scenario]
    r = samples(args.scenario, args.episodes, args.seed, args.max_steps, args.params)
    reach = scenario.sensor_range_m + scenario.agent_radius_m
    print(f"{args.scenario}: {len(r)} agent-steps with the nearest point within range")
    print("| centre distance | samples | " + " | ".join(f"{s} (%)" for s in STATES) + " |")
    print("|---|---|" + "---|" * len(STATES))
    edges = np.linspace(0.0, reach, args.bands + 1)
    for lo, hi in itertools.pairwise(edges):
        chosen = r[(r[:, 0] >= lo) & (r[:, 0] < hi)]
        if len(chosen):
            print(table_row(f"{lo:.3g} to {hi:.3g} m", chosen))
    print(table_row("all", r))


if __name__ == "__main__":
    main()
