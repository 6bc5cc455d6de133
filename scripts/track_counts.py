#!/usr/bin/env python
"""How many tracks does the robot hold, scenario by scenario?

    python scripts/track_counts.py --scenarios paper-20 paper-50 paper-100 --episodes 4 --seed 99

Runs the full stack in process (as ``bench --mode full`` does) for ``--episodes`` episodes of
at most ``--max-steps`` steps each and counts, every control step, the tracks the tracker
publishes (what the uncertainty node receives) and those of them within 0.1, 0.15 and 0.2 m of
the robot's odometry. Prints one Markdown row per scenario: mean and 10th / 50th / 90th
percentiles. The crowd term of the safe-distance cap (``uncertainty.crowd_*``) was set from it.
"""

from __future__ import annotations

import argparse

import numpy as np

from hdagap_bringup.episode import episode_seed
from hdagap_bringup.stack import NavigationStack, StackParams
from hdagap_sim.scenarios import SCENARIOS
from hdagap_sim.world import CrowdWorld

RADII_M = (0.1, 0.15, 0.2)


def counts(scenario_name: str, episodes: int, seed: int, max_steps: int) -> np.ndarray:
    """(steps, 1 + len(RADII_M)): tracks held, and those within each radius of the robot."""
    scenario = SCENARIOS[scenario_name].with_overrides(max_steps=max_steps)
    params = StackParams.for_scenario(scenario, "full")
    rows = []
    for index in range(episodes):
        world = CrowdWorld(scenario, episode_seed(seed, index))
        stack = NavigationStack(params, scenario.make_robot_model(), world.goal_xy_m, scenario.dt_s)
        while world.outcome == "running":
            odom = world.odometry()
            world.step(stack.step(world.scan(), odom))
            tracks = stack.tracks
            d = np.hypot(tracks["x"] - odom.x_m, tracks["y"] - odom.y_m)
            rows.append([len(tracks), *[int((d < r).sum()) for r in RADII_M]])
    return np.array(rows, dtype=float)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=["paper-20", "paper-50", "paper-100"])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--seed", type=int, default=99)
    parser.add_argument("--max-steps", type=int, default=800)
    args = parser.parse_args()
    columns = ["held", *[f"within {r} m" for r in RADII_M]]
    header = " | ".join(f"{c}: mean (p10 / p50 / p90)" for c in columns)
    print(f"| scenario | steps | {header} |")
    print("|---" * (2 + len(columns)) + "|")
    for name in args.scenarios:
        c = counts(name, args.episodes, args.seed, args.max_steps)
        cells = []
        for column in c.T:
            quantiles = " / ".join(f"{q:g}" for q in np.percentile(column, [10, 50, 90]))
            cells.append(f"{column.mean():.2f} ({quantiles})")
        print(f"| {name} | {len(c)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
