#!/usr/bin/env python
"""Do the robust safe distances hold? How often the agent leaves its predicted bound.

    python scripts/bound_coverage.py --scenario eth --episodes 30 --seed 99
    python scripts/bound_coverage.py --scenario paper-100 --episodes 4 --seed 99 --params FILE

Evaluation only: runs the full stack in process (as ``bench --mode full`` does) for
``--episodes`` episodes of at most ``--max-steps`` steps. At every control step each track
within ``--within`` metres of the robot is matched with the true agent nearest it, and the
uncertainty node's own computation (:func:`hdagap_tracking.uncertainty.robust_safe_distances`,
with the stack's parameters, ``r_ins`` 0 and no cap) gives the bound ``sum_n sqrt(k_eps
lambda_n)`` on the error of the track's constant-velocity prediction ``t`` seconds ahead. Theorem
1 of the paper says the agent lies beyond it with probability at most ``epsilon`` (0.05). The
script compares it with where that agent really is ``t`` seconds later (samples whose agent has
left the scene, or been respawned, by then are dropped) and prints, per horizon, the share
beyond the bound, the median error and bound, the share of samples whose capped safe distance
(the stack's ``d_safe_max_m`` and crowd cap, minus ``r_ins``) is smaller than the error, and
the predicted position NEES (mean 2 if the predicted covariance is honest), split by whether
the track's disc touches another track's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from hdagap_bringup.cli import bench_stack_params, episode_sampling_parser
from hdagap_bringup.episode import episode_seed
from hdagap_bringup.stack import NavigationStack
from hdagap_sim.scenarios import SCENARIOS
from hdagap_sim.world import CrowdWorld
from hdagap_tracking import kalman
from hdagap_tracking.uncertainty import contact_tracks, robust_safe_distances, safe_distance_cap

COLUMNS = ("horizon_s", "touching", "error_m", "bound_m", "capped_m", "nees")


def samples(
    scenario_name: str,
    episodes: int,
    seed: int,
    max_steps: int,
    horizons_s: Sequence[float],
    within_m: float,
    files: Sequence[Path] = (),
) -> np.ndarray:
    """One row per track, step and horizon, columns :data:`COLUMNS`."""
    scenario = SCENARIOS[scenario_name].with_overrides(max_steps=max_steps)
    params = bench_stack_params(scenario, "full", files)
    unc = params.uncertainty
    steps = [round(h / unc.dt_s) for h in horizons_s]
    if max(steps) > unc.horizon_steps or min(steps) < 1:
        raise SystemExit(
            f"horizons must lie within the uncertainty node's {unc.horizon_steps} steps of "
            f"{unc.dt_s} s"
        )
    if not math.isclose(unc.dt_s, scenario.dt_s):
        raise SystemExit("the uncertainty step must equal the control step")
    # The bound alone: no inflated radius, no cap.
    bound_params = replace(unc, r_ins_m=0.0, d_safe_max_m=math.inf, crowd_step_m=0.0)
    rows: list[np.ndarray] = []
    for index in range(episodes):
        world = CrowdWorld(scenario, episode_seed(seed, index))
        stack = NavigationStack(params, scenario.make_robot_model(), world.goal_xy_m, scenario.dt_s)
        # Per step: the tracks, the robot's position, and the agents' ids and positions then.
        history: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        while world.outcome == "running":
            command = stack.step(world.scan(), world.odometry())
            history.append(
                (
                    stack.tracks.copy(),
                    world.robot.position,
                    world.agent_ids.copy(),
                    world.agent_xy_m.copy(),
                )
            )
            world.step(command)
        for k, (tracks, robot_xy, ids, agents_xy) in enumerate(history):
            later = [(s, k + s) for s in steps if k + s < len(history)]
            if len(tracks) == 0 or len(agents_xy) == 0 or not later:
                continue
            xy = np.column_stack([tracks["x"], tracks["y"]])
            near = np.hypot(*(xy - robot_xy).T) < within_m
            if not near.any():
                continue
            match = np.linalg.norm(xy[:, None] - agents_xy[None], axis=-1).argmin(axis=1)
            bound = robust_safe_distances(tracks, bound_params, 0.0).d_safe_m
            cap = safe_distance_cap(len(tracks), unc) - unc.r_ins_m
            touching = contact_tracks(tracks)
            # As the bound has it: a touching track's covariance widened first.
            cov0 = tracks["cov"] * np.where(touching, unc.contact_inflation, 1.0)[:, None, None]
            state = np.column_stack([xy, tracks["vx"], tracks["vy"]])
            for s, k_later in later:
                later_ids, later_xy = history[k_later][2], history[k_later][3]
                t = s * unc.dt_s
                predicted, cov = kalman.predict(state, cov0, t, unc.process_noise_q_m2ps3)
                for i in np.flatnonzero(near):
                    j = np.flatnonzero(later_ids == ids[match[i]])
                    if len(j) == 0:
                        continue
                    e = later_xy[j[0]] - predicted[i, :2]
                    nees = float(e @ np.linalg.solve(cov[i, :2, :2], e))
                    error = float(np.hypot(*e))
                    b = float(bound[i, s])
                    rows.append(np.array([t, float(touching[i]), error, b, min(b, cap), nees]))
    return np.vstack(rows) if rows else np.empty((0, len(COLUMNS)))


def table_row(label: str, s: np.ndarray) -> str:
    """One Markdown row of the samples ``s``."""
    return (
        f"| {label} | {len(s)} | {100 * np.mean(s[:, 2] > s[:, 3]):.1f} % "
        f"| {np.median(s[:, 2]) * 1e3:.1f} / {np.median(s[:, 3]) * 1e3:.1f} "
        f"| {100 * np.mean(s[:, 2] > s[:, 4]):.1f} % "
        f"| {s[:, 5].mean():.1f} / {np.percentile(s[:, 5], 90):.1f} |"
    )


def main() -> None:
    parser = episode_sampling_parser(__doc__, "eth", 30)
    parser.add_argument(
        "--horizons", type=float, nargs="+", default=[0.5, 1.0, 2.0, 3.0], help="seconds ahead"
    )
    parser.add_argument(
        "--within",
        type=float,
        default=None,
        help="tracks this close to the robot, m (default: the sensor range)",
    )
    args = parser.parse_args()
    scenario = SCENARIOS[args.scenario]
    within = scenario.sensor_range_m if args.within is None else args.within
    r = samples(
        args.scenario,
        args.episodes,
        args.seed,
        args.max_steps,
        args.horizons,
        within,
        args.params,
    )
    print(
        f"{args.scenario}: tracks within {within:g} m of the robot, "
        f"{args.episodes} episodes of --seed {args.seed}"
    )
    print(
        "| horizon, tracks | samples | beyond the bound | error / bound median (mm) "
        "| beyond the capped safe distance | predicted NEES mean / p90 |"
    )
    print("|---|---|---|---|---|---|")
    for h in args.horizons:
        at = r[np.isclose(r[:, 0], h)]
        for label, chosen in (
            ("all", at),
            ("touching", at[at[:, 1] == 1]),
            ("apart", at[at[:, 1] == 0]),
        ):
            if len(chosen):
                print(table_row(f"{h:g} s, {label}", chosen))


if __name__ == "__main__":
    main()
