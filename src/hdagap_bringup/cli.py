"""Command line of ``python -m hdagap_bringup``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hdagap_bringup.bench import build_report, markdown_table, run_benchmark, write_json
from hdagap_planner.planner import MODES
from hdagap_sim.scenarios import SCENARIOS, Scenario, get_scenario

EXIT_BAD_CONFIG = 2


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper-20", help=f"preset: {', '.join(sorted(SCENARIOS))}")
    p.add_argument("--seed", type=int, default=0, help="run seed (episodes derive theirs from it)")
    p.add_argument("--agents", type=int, help="number of agents")
    p.add_argument("--noise", type=float, help="lidar range noise sigma, m")
    p.add_argument("--speed-min", type=float, help="minimum agent velocity component, m/s")
    p.add_argument("--speed-max", type=float, help="maximum agent velocity component, m/s")
    p.add_argument("--sensor-range", type=float, help="lidar range, m")
    p.add_argument("--beams", type=int, help="lidar beam count")
    p.add_argument("--robot-model", choices=("unicycle", "holonomic"), help="robot dynamics")


def _scenario_from(args: argparse.Namespace) -> Scenario:
    return get_scenario(
        args.scenario,
        n_agents=args.agents,
        range_noise_sigma_m=args.noise,
        speed_min_mps=args.speed_min,
        speed_max_mps=args.speed_max,
        sensor_range_m=args.sensor_range,
        n_beams=args.beams,
        robot_model=args.robot_model,
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m hdagap_bringup",
        description="H-DAGap crowd navigation: run an episode, or benchmark many.",
    )
    sub = parser.add_subparsers(dest="command")

    run = sub.add_parser("run", help="run one episode (the default)")
    _add_scenario_args(run)
    run.add_argument("--mode", default="full", choices=MODES)

    bench = sub.add_parser("bench", help="in-process lockstep benchmark")
    _add_scenario_args(bench)
    bench.add_argument("--episodes", type=int, default=100)
    bench.add_argument("--workers", type=int, default=1)
    bench.add_argument("--mode", default="full", choices=(*MODES, "all"))
    bench.add_argument("--json", type=Path, help="write the JSON report here")
    bench.add_argument("--markdown", type=Path, help="also write the Markdown table here")
    bench.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _bench(args: argparse.Namespace, scenario: Scenario, argv: list[str]) -> int:
    if args.episodes < 1 or args.workers < 1:
        print("error: --episodes and --workers must be >= 1", file=sys.stderr)
        return EXIT_BAD_CONFIG
    modes = MODES if args.mode == "all" else (args.mode,)
    reports = run_benchmark(
        scenario, modes, args.episodes, args.seed, args.workers, progress=not args.no_progress
    )
    document = build_report(scenario, reports, args.seed, ["python", "-m", "hdagap_bringup", *argv])
    table = markdown_table(scenario, reports)
    if args.json:
        write_json(args.json, document)
    if args.markdown:
        args.markdown.write_text(table + "\n")
    print(table)
    return 0


def _run(args: argparse.Namespace, scenario: Scenario) -> int:
    from hdagap_bringup.episode import run_episode
    from hdagap_bringup.stack import StackParams

    result = run_episode(scenario, args.seed, StackParams.for_scenario(scenario, args.mode))
    print(
        f"{scenario.name} seed {args.seed}: {result.outcome} after {result.steps} steps "
        f"({result.time_s:.1f} s sim), min clearance {result.min_clearance_m:.4f} m"
    )
    return 0 if result.outcome == "success" else 1


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0].startswith("-"):
        argv = ["run", *argv]
    args = parser.parse_args(argv)
    try:
        scenario = _scenario_from(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_CONFIG
    if args.command == "bench":
        return _bench(args, scenario, argv)
    return _run(args, scenario)
