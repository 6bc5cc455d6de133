#!/usr/bin/env python
"""Are the tracks' covariances honest? Errors and NEES of the tracks, by how close they stand.

    python scripts/track_nees.py --scenario paper-100 --episodes 4 --seed 99
    python scripts/track_nees.py --scenario eth --episodes 30 --seed 99 --params FILE

Evaluation only: runs the full stack in process (as ``bench --mode full`` does) for
``--episodes`` episodes of at most ``--max-steps`` steps and compares, every control step, each
track within the sensor's range of the robot with the true agent nearest it. The normalised
estimation error squared, ``e^T P^-1 e`` of the position (and of the velocity) against the
track's own covariance block, follows chi-square with 2 degrees of freedom when the covariance
is honest: mean 2, 90th percentile 4.6. Rows split the tracks by the distance to the nearest
other track (what the robot can see: within the sum of two agent radii, the discs touch) and,
for comparison, by the distance from the matched agent to its nearest true neighbour.
``--params`` applies ROS 2 parameter files over the stack's defaults as ``bench --params`` does
(for example another ``process_noise_q_m2ps3`` on the tracker and the uncertainty node).
The covariance inflation of touching tracks (``uncertainty.contact_inflation``) was set from
it.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hdagap_bringup.cli import bench_stack_params, episode_sampling_parser
from hdagap_bringup.episode import episode_seed
from hdagap_bringup.stack import NavigationStack
from hdagap_msgs_py.types import track_columns
from hdagap_sim.scenarios import SCENARIOS
from hdagap_sim.world import CrowdWorld

COLUMNS = ("track_gap", "agent_gap", "pos_err", "vel_err", "pos_nees", "vel_nees")


def samples(
    scenario_name: str, episodes: int, seed: int, max_steps: int, files: Sequence[Path] = ()
) -> np.ndarray:
    """One row per track and step within sensor range of the robot, columns :data:`COLUMNS`."""
    scenario = SCENARIOS[scenario_name].with_overrides(max_steps=max_steps)
    params = bench_stack_params(scenario, "full", files)
    rows: list[np.ndarray] = []
    for index in range(episodes):
        world = CrowdWorld(scenario, episode_seed(seed, index))
        stack = NavigationStack(params, scenario.make_robot_model(), world.goal_xy_m, scenario.dt_s)
        while world.outcome == "running":
            command = stack.step(world.scan(), world.odometry())
            # The tracks are estimates at the scan's time: compare them with the world then,
            # before it steps on.
            tracks, robot_xy = stack.tracks, world.robot.position
            agents_xy, agents_vel = world.agent_xy_m.copy(), world.agent_vel_mps.copy()
            world.step(command)
            if len(tracks) == 0 or len(agents_xy) == 0:
                continue
            xy, vel = track_columns(tracks)
            in_range = np.hypot(*(xy - robot_xy).T) < scenario.sensor_range_m
            match = np.linalg.norm(xy[:, None] - agents_xy[None], axis=-1).argmin(axis=1)
            agents = agents_xy[match]
            e_pos, e_vel = xy - agents, vel - agents_vel[match]
            track_gap = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
            np.fill_diagonal(track_gap, np.inf)
            agent_gap = np.linalg.norm(agents[:, None] - agents_xy[None], axis=-1)
            agent_gap[np.arange(len(match)), match] = np.inf
            cov = tracks["cov"]
            pos_nees = np.einsum(
                "ni,ni->n", e_pos, np.linalg.solve(cov[:, :2, :2], e_pos[..., None])[..., 0]
            )
            vel_nees = np.einsum(
                "ni,ni->n", e_vel, np.linalg.solve(cov[:, 2:, 2:], e_vel[..., None])[..., 0]
            )
            block = np.column_stack(
                [
                    track_gap.min(axis=1),
                    agent_gap.min(axis=1),
                    np.linalg.norm(e_pos, axis=1),
                    np.linalg.norm(e_vel, axis=1),
                    pos_nees,
                    vel_nees,
                ]
            )
            rows.append(block[in_range])
    return np.concatenate(rows) if rows else np.empty((0, len(COLUMNS)))


def table_row(label: str, s: np.ndarray) -> str:
    """One Markdown row: errors (mm, mm/s) and NEES of the samples ``s``."""
    p50, p90 = 50, 90
    return (
        f"| {label} | {len(s)} "
        f"| {np.percentile(s[:, 2], p50) * 1e3:.1f} / {np.percentile(s[:, 2], p90) * 1e3:.1f} "
        f"| {np.percentile(s[:, 3], p50) * 1e3:.1f} / {np.percentile(s[:, 3], p90) * 1e3:.1f} "
        f"| {s[:, 4].mean():.1f} / {np.percentile(s[:, 4], p90):.1f} "
        f"| {s[:, 5].mean():.1f} / {np.percentile(s[:, 5], p90):.1f} |"
    )


def main() -> None:
    parser = episode_sampling_parser(__doc__, "paper-100", 4)
    args = parser.parse_args()
    r = samples(args.scenario, args.episodes, args.seed, args.max_steps, args.params)
    touch_m = 2.0 * SCENARIOS[args.scenario].agent_radius_m
    print(
        f"{args.scenario}: {len(r)} track-steps within sensor range; discs touch below {touch_m} m"
    )
    print(
        "| tracks | samples | position error p50 / p90 (mm) | velocity error p50 / p90 (mm/s) ",
        end="",
    )
    print("| position NEES mean / p90 | velocity NEES mean / p90 |")
    print("|---|---|---|---|---|---|")
    splits = [
        ("nearest other track", 0, (0.0, touch_m, 1.5 * touch_m, 2.0 * touch_m, np.inf)),
        ("true nearest neighbour", 1, (0.0, touch_m, 1.5 * touch_m, np.inf)),
    ]
    for name, column, edges in splits:
        for lo, hi in itertools.pairwise(edges):
            chosen = r[(r[:, column] >= lo) & (r[:, column] < hi)]
            if len(chosen):
                print(table_row(f"{name} {lo:g} to {hi:g} m", chosen))
    print(table_row("all", r))


if __name__ == "__main__":
    main()
