"""Command line of ``python -m hdagap_bringup``.

* ``run`` (the default): the simulated graph, one episode, recorded; exit 0 on success.
* ``robot``: the stack on a robot's live topics, until Ctrl-C.
* ``replay RUN.mcap``: play a recording; ``--live-stack`` runs the stack on its sensor inputs.
* ``bench``: many episodes, in-process (the paper's tables) or ``--graph`` through the processes.
* ``episode``: one in-process episode (no ROS at all).
* ``plot RUN.mcap -o run.png``: the episode's picture from its recording (or ``plot a.json ...``:
  success and collision rates of ``bench`` reports).
* ``recover RUN.mcap -o FIXED.mcap``: a closed copy of a recording whose recorder was killed.

Exit codes: 0 success, 1 the episode ended in a collision or timeout, 2 bad configuration (the
message names the parameter), 3 a node died or did not answer, 130 interrupted.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import uuid
from collections.abc import Sequence
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from hdagap_bringup.bench import (
    MODE_SETS,
    POLICIES,
    aggregate,
    build_report,
    markdown_table,
    run_benchmark,
    write_json,
)
from hdagap_bringup.compare import compare_reports, format_comparison, load_side
from hdagap_bringup.graph import (
    DEFAULT_SCENARIO,
    NODES,
    STACK_NODES,
    FlatParams,
    ParameterError,
    check_graph,
    check_node,
    load_parameters,
    merge_parameters,
    node_parameters,
    number,
    planner_params,
    safety_params,
    scenario_of,
    staleness_params,
    tracking_params,
    uncertainty_params,
)
from hdagap_bringup.oracle import ORACLE_TRACKS
from hdagap_bringup.peers import PEERS, PeerParams
from hdagap_bringup.stack import StackParams
from hdagap_msgs_py.validation import InvalidParametersError
from hdagap_planner.planner import MODES
from hdagap_sim.scenarios import SCENARIOS, Scenario, get_scenario
from hdagap_sim.world import episode_crossing

EXIT_BAD_CONFIG = 2
EXIT_NODE_FAILED = 3
DEFAULT_RATE = 5.0
"""Real-time factor of ``run``: what a 2-core machine keeps up with while recording. At 10 the
stack there fell behind the clock (lockstep, it manages ~110-140 steps/s): the safety node
braked on stale input in 1-4 % of the steps, and 2 runs of 8 ended braked in the crowd, hit."""
LOCKSTEP_ODOM_WAIT_S = 60.0


def _add_stack_scale_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scenario",
        default=DEFAULT_SCENARIO,
        help="run the stack parameters of this scenario's robot, lidar and agents (e.g. eth: a "
        "1.0 m/s robot, 8 m lidar, people of 0.3 m; default paper-20, the paper's scale); "
        "--params files override them",
    )


def _stack_scenario(args: argparse.Namespace) -> Scenario:
    """The scenario whose stack parameters ``robot`` and ``replay --live-stack`` run."""
    if args.scenario not in SCENARIOS:
        raise ParameterError(
            "bringup",
            "--scenario",
            f"unknown scenario {args.scenario!r}; known: {', '.join(sorted(SCENARIOS))}",
        )
    return get_scenario(args.scenario)


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper-20", help=f"preset: {', '.join(sorted(SCENARIOS))}")
    p.add_argument("--seed", type=int, default=0, help="run seed (episodes derive theirs from it)")
    p.add_argument("--agents", type=int, help="number of agents")
    p.add_argument("--noise", type=float, help="lidar range noise sigma, m")
    p.add_argument("--speed-min", type=float, help="minimum agent velocity component, m/s")
    p.add_argument("--speed-max", type=float, help="maximum agent velocity component, m/s")
    p.add_argument("--sensor-range", type=float, help="lidar range, m")
    p.add_argument("--beams", type=int, help="lidar beam count")
    p.add_argument(
        "--fov",
        type=float,
        metavar="DEG",
        help="lidar field of view centred on the heading, degrees (default 360); without --beams "
        "the beams keep the full scan's angular increment (180 -> 181 beams of 1 degree)",
    )
    p.add_argument("--robot-model", choices=("unicycle", "holonomic"), help="robot dynamics")


def _add_graph_args(p: argparse.ArgumentParser, *, record_default: str) -> None:
    add_params_arg(p, "ROS 2 parameter file (node: ros__parameters: ...) over the defaults")
    p.add_argument("--record", type=Path, metavar="PATH", help=f"MCAP to write ({record_default})")
    p.add_argument("--no-record", action="store_true", help="record nothing")
    p.add_argument(
        "--domain-id",
        type=int,
        help="ROS_DOMAIN_ID (default: the environment's, else a free one; robot mode: 0)",
    )
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders go")
    p.add_argument("--no-status", action="store_true", help="no live status line")


SCENARIO_FLAGS = {
    "fov_rad": "--fov",
    "n_agents": "--agents",
    "range_noise_sigma_m": "--noise",
    "speed_min_mps": "--speed-min",
    "speed_max_mps": "--speed-max",
    "sensor_range_m": "--sensor-range",
    "n_beams": "--beams",
    "robot_model": "--robot-model",
}
"""Scenario fields the command line sets: a bad value is reported under its flag."""

MAX_DOMAIN_ID = 232
"""The largest ROS_DOMAIN_ID (Fast DDS port arithmetic; ROS 2 documents 0-232 on Linux)."""


def _scenario_from(args: argparse.Namespace) -> Scenario:
    """The scenario of the command line.

    Raises:
        ParameterError: an unknown scenario, or a flag's value out of range (naming the flag).
    """
    if args.seed < 0:
        raise ParameterError("bringup", "--seed", f"must be >= 0, got {args.seed}")
    if args.fov is not None and not 0 < args.fov <= 360:
        raise ParameterError("bringup", "--fov", f"must be in (0, 360] degrees, got {args.fov}")
    fov_rad = None if args.fov is None else math.radians(args.fov)
    beams = args.beams
    if fov_rad is not None and beams is None and fov_rad < 2 * math.pi:
        full = SCENARIOS[args.scenario].n_beams if args.scenario in SCENARIOS else 0
        # The same increment as the full circle's, with a beam on each end of the sector.
        beams = round(full * fov_rad / (2 * math.pi)) + 1
    overrides = {
        "fov_rad": fov_rad,
        "n_agents": args.agents,
        "range_noise_sigma_m": args.noise,
        "speed_min_mps": args.speed_min,
        "speed_max_mps": args.speed_max,
        "sensor_range_m": args.sensor_range,
        "n_beams": beams,
        "robot_model": args.robot_model,
    }
    if args.scenario not in SCENARIOS:
        raise ParameterError(
            "bringup",
            "--scenario",
            f"unknown scenario {args.scenario!r}; known: {', '.join(sorted(SCENARIOS))}",
        )
    try:
        return get_scenario(args.scenario, **overrides)
    except InvalidParametersError as err:
        # The first problem of a flag given (--speed-max below the preset's minimum speed shows
        # up as speed_min_mps first); the scenario's own field otherwise.
        given = [(f, p) for f, p in err.problems.items() if overrides.get(f) is not None]
        field, problem = (given or list(err.problems.items()))[0]
        flag = SCENARIO_FLAGS[field] if given else f"--scenario ({field})"
        raise ParameterError("bringup", flag, problem) from None


def _positive(flag: str, value: float) -> float:
    """A flag's value that must be finite and > 0 (rates).

    Raises:
        ParameterError: naming the flag.
    """
    if not (math.isfinite(value) and value > 0):
        raise ParameterError("bringup", flag, f"must be finite and > 0, got {value}")
    return value


def _check_domain_id(args: argparse.Namespace) -> None:
    """``--domain-id`` (or an inherited ``ROS_DOMAIN_ID``) within 0..232.

    Raises:
        ParameterError: naming the flag or the environment variable.
    """
    if args.domain_id is not None:
        if not 0 <= args.domain_id <= MAX_DOMAIN_ID:
            raise ParameterError(
                "bringup", "--domain-id", f"must be in 0..{MAX_DOMAIN_ID}, got {args.domain_id}"
            )
        return
    inherited = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if inherited and not (inherited.isdigit() and int(inherited) <= MAX_DOMAIN_ID):
        raise ParameterError(
            "bringup",
            "ROS_DOMAIN_ID",
            f"must be an integer in 0..{MAX_DOMAIN_ID}, got {inherited!r}",
        )


def _robot_remaps(args: argparse.Namespace) -> dict[str, str]:
    """The robot's topics as remappings of the graph's: valid ROS names, distinct, and none of
    the graph's other topics.

    Raises:
        ParameterError: naming the flag.
    """
    from rclpy.expand_topic_name import expand_topic_name
    from rclpy.validate_full_topic_name import validate_full_topic_name

    from hdagap_msgs_py.topics import CMD_VEL, ODOM, SCAN, TOPICS_BY_NAME

    flags = (
        ("--scan-topic", SCAN, args.scan_topic),
        ("--odom-topic", ODOM, args.odom_topic),
        ("--cmd-vel-topic", CMD_VEL, args.cmd_vel_topic),
    )
    resolved: dict[str, str] = {}
    for flag, source, target in flags:
        try:
            name = expand_topic_name(target, "bringup", "/")
            validate_full_topic_name(name)
        except Exception as err:  # rclpy's name exceptions share no narrower base class
            reason = str(err).splitlines()[0].split(", at /")[0] or type(err).__name__
            raise ParameterError(
                "bringup", flag, f"{target!r} is not a topic name: {reason}"
            ) from None
        if name in resolved.values() or (name in TOPICS_BY_NAME and name != source):
            raise ParameterError("bringup", flag, f"{target!r} is another topic of the graph")
        resolved[source] = name
    return {source: target for source, target in resolved.items() if source != target}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m hdagap_bringup",
        description=(
            "H-DAGap crowd navigation as a ROS 2 node graph. Without a command: `run`, one "
            "simulated episode of paper-20 through the graph, recorded to runs/<UTC time>/."
        ),
    )
    sub = parser.add_subparsers(dest="command")

    run = sub.add_parser("run", help="one episode through the simulated graph (the default)")
    _add_scenario_args(run)
    run.add_argument("--mode", default="full", choices=MODES, help="ablation (SSA only in full)")
    run.add_argument(
        "--rate",
        type=float,
        default=DEFAULT_RATE,
        help=(
            f"real-time factor of the simulation (default {DEFAULT_RATE:g}: paper-20's ~110-170 s "
            "of simulated time take ~22-34 s)"
        ),
    )
    run.add_argument(
        "--lockstep",
        action="store_true",
        help="deterministic: each step waits for its /cmd_vel and planner (ignores --rate)",
    )
    run.add_argument(
        "--nodes",
        help=f"start only these ({','.join(('sim', *STACK_NODES, 'recorder'))}); the others "
        "may run elsewhere on the same ROS_DOMAIN_ID",
    )
    _add_graph_args(run, record_default="default runs/<UTC time>/run.mcap")

    robot = sub.add_parser("robot", help="the stack on a robot's topics, until Ctrl-C")
    robot.add_argument("--scan-topic", default="/scan", help="the robot's LaserScan topic")
    robot.add_argument("--odom-topic", default="/odom", help="the robot's Odometry topic")
    robot.add_argument("--cmd-vel-topic", default="/cmd_vel", help="the robot's Twist input")
    robot.add_argument(
        "--goal", type=float, nargs=2, metavar=("X", "Y"), help="goal in odom, m (else /goal_pose)"
    )
    robot.add_argument("--mode", default="full", choices=MODES)
    _add_stack_scale_arg(robot)
    robot.add_argument(
        "--nodes", help=f"start only these of {','.join((*STACK_NODES, 'recorder'))}"
    )
    _add_graph_args(robot, record_default="default runs/<UTC time>/run.mcap")

    replay = sub.add_parser("replay", help="play a recording (optionally into the live stack)")
    replay.add_argument("recording", type=Path, help="an MCAP written by the recorder")
    replay.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    replay.add_argument(
        "--live-stack",
        action="store_true",
        help="play only /scan /odom /clock /goal_pose and run tracking -> safety on them",
    )
    replay.add_argument("--mode", default="full", choices=MODES)
    _add_stack_scale_arg(replay)
    _add_graph_args(replay, record_default="--live-stack: default runs/<UTC time>/run.mcap")

    bench = sub.add_parser("bench", help="many episodes: in-process, or --graph through processes")
    _add_scenario_args(bench)
    bench.add_argument("--episodes", type=int, default=100)
    bench.add_argument("--workers", type=int, default=1, help="in-process worker processes")
    bench.add_argument(
        "--mode",
        default="full",
        choices=(*POLICIES, *MODE_SETS),
        help="a policy: hdagap's ablations (sgap, the static-gap planner, dagap, dagap_cfs, "
        "full) or a peer (orca, ssa_only); 'all' runs every policy, 'ablations' hdagap's four "
        "(--graph: hdagap's only)",
    )
    bench.add_argument("--json", type=Path, help="write the JSON report here")
    bench.add_argument("--markdown", type=Path, help="also write the Markdown table here")
    bench.add_argument(
        "--plot",
        type=Path,
        metavar="PNG",
        help="success / collision summary picture (default with --json: beside it, .png)",
    )
    bench.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_oracle_arg(bench)
    bench.add_argument(
        "--graph",
        action="store_true",
        help="run each episode through the node processes and DDS (adds latency_ms)",
    )
    bench.add_argument(
        "--rate",
        type=float,
        help="--graph: real-time factor instead of lockstep (the default: outcomes as in-process)",
    )
    add_params_arg(bench)

    recover = sub.add_parser(
        "recover",
        help="copy what an unclosed recording (a killed recorder) holds into a closed one",
    )
    recover.add_argument("recording", type=Path, help="the MCAP, closed or not")
    recover.add_argument("-o", "--output", type=Path, required=True, help="the MCAP to write")

    compare = sub.add_parser(
        "compare",
        help="pair two sets of bench JSON reports episode by episode: intervals and an exact test",
    )
    compare.add_argument(
        "--before", type=Path, nargs="+", required=True, metavar="JSON", help="the baseline"
    )
    compare.add_argument(
        "--after", type=Path, nargs="+", required=True, metavar="JSON", help="the change"
    )
    compare.add_argument(
        "--before-mode", help="the policy to take from --before reports holding several"
    )
    compare.add_argument("--after-mode", help="the policy to take from --after reports")
    compare.add_argument("--json", type=Path, help="also write the comparison here")

    episode = sub.add_parser("episode", help="one in-process episode (no processes, no DDS)")
    _add_scenario_args(episode)
    episode.add_argument("--mode", default="full", choices=POLICIES)
    episode.add_argument(
        "--index",
        type=int,
        metavar="I",
        help="run episode I of `bench --seed SEED` (the same episode seed); without it --seed "
        "is the episode's own seed",
    )
    add_params_arg(episode, "ROS 2 parameter file over the stack's defaults, as for bench")
    _add_oracle_arg(episode)

    plot = sub.add_parser("plot", help="picture of a recorded run, or of bench JSON reports")
    plot.add_argument("inputs", type=Path, nargs="+", help="one RUN.mcap, or bench JSON reports")
    plot.add_argument("-o", "--output", type=Path, required=True, help="the PNG to write")
    plot.add_argument(
        "--snapshot-period",
        type=float,
        default=10.0,
        help="draw the agents every this many seconds of the run (default %(default)s)",
    )
    return parser


# --- parameters ----------------------------------------------------------------------------------


def resolve_parameters(
    scenario: Scenario,
    stack: StackParams,
    nodes: Sequence[str],
    *,
    sim_time: bool,
    user_files: Sequence[Path] = (),
    runtime: dict[str, FlatParams] | None = None,
) -> dict[str, FlatParams]:
    """Every node's parameters: defaults for the scenario, then the user's files, then what the
    command line fixes (``runtime``), all checked.

    A file's section for a node this run does not start is checked all the same (the file may
    be meant for a run that does), and so are the checks across nodes.

    Raises:
        ParameterError: naming the parameter at fault and the parameter file that set it.
    """
    documents = [(path, load_parameters(path)) for path in user_files]
    sections = {node for _, document in documents for node in document if node in NODES}
    checked = [*nodes, *(n for n in NODES if n in sections and n not in nodes and n != "recorder")]
    merged = {n: node_parameters(scenario, stack, n) for n in checked}
    for name in nodes:
        if name != "sim" and sim_time:
            merged[name]["use_sim_time"] = True
    origin: dict[tuple[str, str], Path] = {}
    for path, document in documents:
        try:
            merged = merge_parameters(merged, [document])
        except ParameterError as err:
            raise err.with_source(path) from None
        for node, values in document.items():
            for target in merged if node == "*" else [node]:
                origin.update({(target, name): path for name in values})
    for name, values in (runtime or {}).items():
        if name in merged:
            merged[name].update(values)
    try:
        for name, flat in merged.items():
            check_node(name, flat)
        sim, planner = merged.get("sim"), merged.get("planner")
        if sim and planner and sim["scenario.dt_s"] != planner["planner.dt_s"]:
            raise ParameterError(
                "planner", "planner.dt_s", "must equal the simulator's scenario.dt_s"
            )
        check_graph(merged, lockstep=bool(merged.get("sim", {}).get("lockstep", False)))
    except ParameterError as err:
        source = origin.get((err.node, err.name))
        raise (err.with_source(source) if source else err) from None
    return {n: merged[n] for n in nodes}


def _select_nodes(spec: str | None, available: Sequence[str]) -> tuple[str, ...]:
    if spec is None:
        return tuple(available)
    chosen = tuple(n.strip() for n in spec.split(",") if n.strip())
    unknown = [n for n in chosen if n not in available]
    if unknown or not chosen:
        raise ParameterError(
            "bringup",
            "--nodes",
            f"unknown node(s) {unknown or '(none)'}; known: {', '.join(available)}",
        )
    return chosen


def _scratch_dir(prefix: str) -> Path:
    """A fresh folder name in the temporary directory (created by the run, removed after it)."""
    return Path(tempfile.gettempdir()) / f"{prefix}{uuid.uuid4().hex[:12]}"


def _run_dir(args: argparse.Namespace, recording: bool) -> tuple[Path, Path | None, bool]:
    """``(run folder, MCAP path or None, keep the folder)``."""
    if args.record is not None and not args.no_record:
        if args.record.exists():
            raise ParameterError("bringup", "--record", f"{args.record} exists")
        return args.record.parent, args.record, True
    if args.no_record or not recording:
        return _scratch_dir("hdagap-run-"), None, False
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    folder = args.runs_dir / stamp
    suffix = 1
    while folder.exists():
        suffix += 1
        folder = args.runs_dir / f"{stamp}-{suffix}"
    return folder, folder / "run.mcap", True


def _runtime_files(plan_dir: Path) -> dict[str, FlatParams]:
    """Where the stack nodes write their statistics."""
    return {n: {"stats_file": str(plan_dir / "stats" / f"{n}.json")} for n in STACK_NODES}


def _sim_runtime(
    run_dir: Path,
    seed: int,
    lockstep: bool,
    rate: float | None,
    expected: Sequence[str],
) -> dict[str, FlatParams]:
    """What the command line fixes of a simulated run's parameters."""
    runtime = _runtime_files(run_dir)
    runtime["sim"] = {
        "seed": seed,
        "lockstep": lockstep,
        "real_time_factor": 1.0 if lockstep or rate is None else float(rate),
        "result_file": str(run_dir / "result.json"),
        "wait_for_nodes": ",".join(expected),
        "wait_for_planner": True,
    }
    runtime["planner"]["lockstep"] = lockstep
    runtime["safety"]["publish_stamped_cmd"] = True
    if lockstep:
        # The odometry of every step comes; a node must never fall back to an older one.
        for name in ("tracking", "planner", "safety"):
            runtime[name]["odom_wait_s"] = LOCKSTEP_ODOM_WAIT_S
    return runtime


# --- commands ------------------------------------------------------------------------------------


def _percentile_ms(samples: Sequence[float], q: float) -> float | None:
    return round(float(np.percentile(1e3 * np.asarray(samples), q)), 4) if len(samples) else None


def _latency_line(latency_s: Sequence[float]) -> str:
    if not latency_s:
        return "scan -> /cmd_vel latency: no samples"
    return (
        f"scan -> /cmd_vel latency: p50 {_percentile_ms(latency_s, 50):.2f} ms, "
        f"p99 {_percentile_ms(latency_s, 99):.2f} ms over {len(latency_s)} steps"
    )


def _cmd_run(args: argparse.Namespace, scenario: Scenario) -> int:
    from hdagap_bringup import orchestrator

    graph = ("sim", *STACK_NODES, "recorder")
    nodes = _select_nodes(args.nodes, graph)
    if args.no_record:
        nodes = tuple(n for n in nodes if n != "recorder")
    if not args.lockstep:
        _positive("--rate", args.rate)
    run_dir, record, keep = _run_dir(args, recording="recorder" in nodes)
    if record is None:
        nodes = tuple(n for n in nodes if n != "recorder")
    expected = [n for n in (*STACK_NODES, "recorder") if n != "recorder" or record is not None]
    runtime = _sim_runtime(run_dir, args.seed, args.lockstep, args.rate, expected)
    params = resolve_parameters(
        scenario,
        StackParams.for_scenario(scenario, args.mode),
        [n for n in graph if n != "recorder" or record is not None],
        sim_time=True,
        user_files=args.params,
        runtime=runtime,
    )
    label = f"{scenario.name} seed {args.seed}" + (
        " lockstep" if args.lockstep else f" x{args.rate:g}"
    )
    plan = orchestrator.RunPlan(
        mode="sim",
        params=params,
        nodes=nodes,
        run_dir=run_dir,
        record=record,
        keep_run_dir=keep,
        domain_id=args.domain_id,
        default_domain_id=0 if args.nodes else None,
        goal_xy_m=episode_crossing(
            scenario_of(params["sim"]) if "sim" in params else scenario, args.seed
        ).goal_xy_m,
        label=label,
        status=not args.no_status,
    )
    outcome = orchestrator.run(plan)
    if outcome.result is not None:
        r = outcome.result
        wall = max(r["wall_s"], 1e-9)
        print(
            f"{label}: {r['outcome']}{_failure_text(r.get('failure_mode'))} after {r['steps']} "
            f"steps ({r['time_s']:.1f} s sim, {r['wall_s']:.1f} s wall, "
            f"{r['steps'] / wall:.0f} steps/s){_recording_text(r.get('recording_start_s'))}, "
            f"min clearance {r['min_clearance_m']:.4f} m{_hit_text(r.get('hit_agent_id'))}"
        )
        print(_latency_line(r["latency_s"]))
    elif outcome.interrupted:
        print(f"{label}: interrupted")
    elif "sim" not in nodes and outcome.exit_code == 0:
        print(f"{label}: stopped ({outcome.commands} /cmd_vel seen)")
    if record is not None and outcome.exit_code != EXIT_BAD_CONFIG:
        print(f"recording: {record} (parameters: {plan.params_file})")
    return outcome.exit_code


def _cmd_robot(args: argparse.Namespace) -> int:
    from hdagap_bringup import orchestrator

    nodes = _select_nodes(args.nodes, (*STACK_NODES, "recorder"))
    remaps = _robot_remaps(args)
    run_dir, record, keep = _run_dir(args, recording="recorder" in nodes and not args.no_record)
    if record is None:
        nodes = tuple(n for n in nodes if n != "recorder")
    scenario = _stack_scenario(args)
    runtime = _runtime_files(run_dir)
    if args.goal is not None and not all(math.isfinite(v) for v in args.goal):
        raise ParameterError("bringup", "--goal", f"must be finite, got {args.goal}")
    if args.goal is not None:
        for name in ("planner", "safety"):
            runtime.setdefault(name, {}).update(
                {"goal_source": "parameter", "goal_x_m": args.goal[0], "goal_y_m": args.goal[1]}
            )
    params = resolve_parameters(
        scenario,
        StackParams.for_scenario(scenario, args.mode),
        [*STACK_NODES, *(["recorder"] if record is not None else [])],
        sim_time=False,
        user_files=args.params,
        runtime=runtime,
    )
    plan = orchestrator.RunPlan(
        mode="robot",
        params=params,
        nodes=nodes,
        run_dir=run_dir,
        record=record,
        keep_run_dir=keep,
        remaps=remaps,
        domain_id=args.domain_id,
        default_domain_id=0,
        goal_xy_m=tuple(args.goal) if args.goal else None,
        label="robot",
        status=not args.no_status,
    )
    outcome = orchestrator.run(plan)
    if outcome.exit_code == 0:
        seen = f"{outcome.commands} {args.cmd_vel_topic} seen"
        print(f"robot: stopped after {outcome.wall_s:.1f} s, {seen}")
    if record is not None:
        print(f"recording: {record} (parameters: {plan.params_file})")
    return outcome.exit_code


def _cmd_replay(args: argparse.Namespace) -> int:
    from mcap.exceptions import McapError

    from hdagap_bringup import orchestrator
    from hdagap_bringup.mcap_io import Recording
    from hdagap_msgs_py.topics import SENSOR_INPUTS

    if not args.recording.is_file():
        raise ParameterError("bringup", "recording", f"no such file {args.recording}")
    _positive("--rate", args.rate)
    try:
        recorded = Recording(args.recording).topics
    except (McapError, OSError) as err:
        raise ParameterError(
            "bringup", "recording", f"cannot read {args.recording}: {err}"
        ) from None
    nodes: tuple[str, ...] = ()
    params: dict[str, FlatParams] = {}
    record = None
    run_dir = _scratch_dir("hdagap-replay-")
    keep = False
    if args.live_stack:
        run_dir, record, keep = _run_dir(args, recording=not args.no_record)
        nodes = (*STACK_NODES, *(["recorder"] if record is not None else []))
        scenario = _stack_scenario(args)
        params = resolve_parameters(
            scenario,
            StackParams.for_scenario(scenario, args.mode),
            nodes,
            sim_time=True,
            user_files=args.params,
            runtime=_runtime_files(run_dir),
        )
    topics = tuple(t for t in SENSOR_INPUTS if t in recorded) if args.live_stack else None
    plan = orchestrator.RunPlan(
        mode="replay",
        params=params,
        nodes=nodes,
        run_dir=run_dir,
        record=record,
        keep_run_dir=keep,
        domain_id=args.domain_id,
        label=f"replay {args.recording.name}",
        status=not args.no_status,
        replay=orchestrator.ReplayPlan(args.recording, args.rate, topics),
    )
    outcome = orchestrator.run(plan)
    if outcome.playback is not None:
        from hdagap_bringup.player import format_report

        print(format_report(outcome.playback))
    if outcome.exit_code == 0:
        what = f", live stack sent {outcome.commands} /cmd_vel" if args.live_stack else ""
        print(f"replay of {args.recording}: done in {outcome.wall_s:.1f} s{what}")
        if record is not None:
            print(f"recording: {record} (parameters: {plan.params_file})")
    return outcome.exit_code


def episode_sampling_parser(
    doc: str | None, scenario: str = "paper-100", episodes: int = 4
) -> argparse.ArgumentParser:
    """The arguments the bench-style evaluation scripts share: ``--scenario``, ``--episodes``,
    ``--seed`` (99) and ``--max-steps`` (800) per episode, and ``--params`` as for ``bench``.
    The description is the first line of ``doc``."""
    parser = argparse.ArgumentParser(description=(doc or "").split("\n")[0])
    parser.add_argument("--scenario", default=scenario)
    parser.add_argument("--episodes", type=int, default=episodes)
    parser.add_argument("--seed", type=int, default=99)
    parser.add_argument("--max-steps", type=int, default=800)
    add_params_arg(parser, "ROS 2 parameter file over the stack's defaults, as for bench")
    return parser


def add_params_arg(
    parser: argparse.ArgumentParser,
    help_text: str = "ROS 2 parameter file over the stack's defaults (node: ros__parameters: ...)",
) -> None:
    """``--params FILE``, repeatable: ROS 2 parameter files, applied in the order given (the
    bench-style scripts take it too)."""
    parser.add_argument(
        "--params",
        type=Path,
        action="append",
        default=[],
        metavar="FILE",
        help=f"{help_text}; repeatable",
    )


def _add_oracle_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--oracle-tracks",
        default="none",
        choices=ORACLE_TRACKS,
        help="evaluation only: hand the policy ground-truth tracks instead of its tracker's "
        "(in_range: every agent the lidar could reach; state / velocity: the tracker's tracks "
        "moved onto the true state / velocity; held: the agents the tracker has a track on, "
        "exactly; visible: the agents the scan's beams meet, exactly); in-process only",
    )


def _cmd_bench(args: argparse.Namespace, scenario: Scenario, argv: list[str]) -> int:
    for flag, value in (("--episodes", args.episodes), ("--workers", args.workers)):
        if value < 1:
            raise ParameterError("bringup", flag, f"must be >= 1, got {value}")
    if args.graph and args.rate is not None:
        _positive("--rate", args.rate)
    modes = MODE_SETS.get(args.mode, (args.mode,))
    if args.graph:
        if args.oracle_tracks != "none":
            print(
                "error: --oracle-tracks is in-process only (the nodes never see ground truth)",
                file=sys.stderr,
            )
            return EXIT_BAD_CONFIG
        if args.mode in PEERS:
            print(f"error: --mode {args.mode} is a peer, in-process only", file=sys.stderr)
            return EXIT_BAD_CONFIG
        if args.mode == "all":
            print(f"note: --graph runs hdagap's modes, not {', '.join(PEERS)}", file=sys.stderr)
            modes = MODES
        reports = {}
        for mode in modes:
            report = _graph_benchmark(args, scenario, mode)
            if report is None:
                return EXIT_NODE_FAILED
            reports[mode] = report
    else:
        stacks = {m: bench_policy_params(scenario, m, args.params) for m in modes}
        reports = run_benchmark(
            scenario,
            modes,
            args.episodes,
            args.seed,
            args.workers,
            progress=not args.no_progress,
            stack_params=stacks,
            oracle_tracks=args.oracle_tracks,
        )
    command = ["python", "-m", "hdagap_bringup", *argv]
    document = build_report(scenario, reports, args.seed, command)
    table = markdown_table(scenario, reports)
    if args.json:
        write_json(args.json, document)
    if args.markdown:
        args.markdown.write_text(table + "\n")
    picture = args.plot or (args.json.with_suffix(".png") if args.json else None)
    if picture is not None:
        from hdagap_bringup.plot import plot_benchmark

        plot_benchmark([document], picture)
    print(table)
    if args.graph:
        for mode, report in reports.items():
            lat = report["latency_ms"]["scan_to_cmd_vel"]
            print(
                f"{mode}: scan -> /cmd_vel p50 {lat['p50']} ms, p99 {lat['p99']} ms (n={lat['n']})"
            )
    return 0


def bench_policy_params(
    scenario: Scenario, mode: str, files: Sequence[Path]
) -> StackParams | PeerParams:
    """A policy's in-process parameters: :func:`bench_stack_params` for hdagap's modes; a peer
    takes the tracking, reference and SSA parameters of the ``full`` stack so made."""
    if mode in PEERS:
        return PeerParams.for_scenario(scenario, mode, bench_stack_params(scenario, "full", files))
    return bench_stack_params(scenario, mode, files)


def bench_stack_params(scenario: Scenario, mode: str, files: Sequence[Path]) -> StackParams:
    """The in-process stack's parameters: the mode's defaults with the stack nodes' sections of
    the user's parameter files applied, exactly as the nodes would read them.

    Raises:
        ParameterError: a parameter the in-process benchmark cannot honour (the robot's limits
            and model come from the scenario flags, the mode from ``--mode``), or a bad file.
    """
    base = StackParams.for_scenario(scenario, mode)
    if not files:
        return base
    nodes = ("sim", *STACK_NODES)
    merged = resolve_parameters(scenario, base, nodes, sim_time=False, user_files=files)
    detector, tracker = tracking_params(merged["tracking"])
    planner, schedule = planner_params(merged["planner"])
    _, reference, ssa = safety_params(merged["safety"])
    stack = replace(
        base,
        detector=detector,
        tracker=tracker,
        uncertainty=uncertainty_params(merged["uncertainty"]),
        planner=planner,
        schedule=schedule,
        reference=reference,
        ssa=ssa,
        staleness=staleness_params(merged["safety"]),
        goal_tolerance_m=number(merged["safety"], "goal_tolerance_m", "safety"),
    )

    def source(node: str, name: str) -> Path | None:
        return next((f for f in files if name in load_parameters(f).get(node, {})), None)

    if planner.mode != mode:
        raise ParameterError(
            "planner",
            "planner.mode",
            "the benchmark sets it with --mode",
            source("planner", "planner.mode"),
        )
    for node in nodes:
        applied = node_parameters(scenario, stack, node)
        for name, value in merged[node].items():
            if name in applied and applied[name] != value:
                why = (
                    "the in-process benchmark takes the scenario from --scenario and its flags"
                    if node == "sim"
                    else "the in-process benchmark cannot apply it"
                )
                raise ParameterError(
                    node, name, f"{why} (see --help; or --graph)", source(node, name)
                )
    return stack


def _graph_benchmark(
    args: argparse.Namespace, scenario: Scenario, mode: str
) -> dict[str, Any] | None:
    """Episodes through the processes, aggregated like the in-process benchmark (+ latency)."""
    from tqdm import tqdm

    from hdagap_bringup import orchestrator
    from hdagap_bringup.episode import episode_seed

    lockstep = args.rate is None
    episodes: list[dict[str, Any]] = []
    timings: dict[str, list[float]] = {}
    latency_s: list[float] = []
    bar = tqdm(
        total=args.episodes,
        desc=f"{scenario.name} {mode} graph",
        unit="ep",
        disable=args.no_progress,
    )
    for index in range(args.episodes):
        seed = episode_seed(args.seed, index)
        run_dir = _scratch_dir("hdagap-bench-")
        nodes = ("sim", *STACK_NODES)
        runtime = _sim_runtime(run_dir, seed, lockstep, args.rate, STACK_NODES)
        params = resolve_parameters(
            scenario,
            StackParams.for_scenario(scenario, mode),
            nodes,
            sim_time=True,
            user_files=args.params,
            runtime=runtime,
        )
        plan = orchestrator.RunPlan(
            mode="sim",
            params=params,
            nodes=nodes,
            run_dir=run_dir,
            keep_run_dir=False,
            status=False,
            label=f"{scenario.name} episode {index}",
        )
        outcome = orchestrator.run(plan)
        if outcome.result is None:
            bar.close()
            print(
                f"error: episode {index} (seed {seed}) did not finish: {outcome.failure}; "
                f"run folder {run_dir}",
                file=sys.stderr,
            )
            return None
        node_timings, counters = orchestrator.merge_node_stats(outcome.stats)
        for module, samples in node_timings.items():
            timings.setdefault(module, []).extend(samples)
        r = outcome.result
        latency_s.extend(r["latency_s"])
        episodes.append(
            {
                "index": index,
                "seed": seed,
                "outcome": r["outcome"],
                "steps": r["steps"],
                "time_s": r["time_s"],
                "min_clearance_m": r["min_clearance_m"],
                "failure_mode": r["failure_mode"],
                "hit_agent_id": r["hit_agent_id"],
                "recording_start_s": r["recording_start_s"],
                "counters": counters,
            }
        )
        bar.update()
    bar.close()
    report = aggregate(episodes, timings)
    report["latency_ms"] = {
        "scan_to_cmd_vel": {
            "p50": _percentile_ms(latency_s, 50),
            "p99": _percentile_ms(latency_s, 99),
            "n": len(latency_s),
        }
    }
    report["graph"] = {"lockstep": lockstep, "real_time_factor": args.rate, "nodes": list(nodes)}
    return report


def _cmd_recover(args: argparse.Namespace) -> int:
    from mcap.exceptions import McapError

    from hdagap_bringup.mcap_io import recover

    if args.output.exists() or args.output.resolve() == args.recording.resolve():
        raise ParameterError("bringup", "--output", f"{args.output} exists")
    try:
        recording = recover(args.recording, args.output)
    except (McapError, OSError) as err:
        args.output.unlink(missing_ok=True)
        raise ParameterError(
            "bringup", "recording", f"cannot read {args.recording}: {err}"
        ) from None
    state = "closed" if recording.complete else f"unclosed, {recording.recovered_bytes} B readable"
    counts = ", ".join(f"{t} {n}" for t, n in recording.message_counts.items() if n)
    print(f"{args.recording} ({state}) -> {args.output}: {counts}")
    return 0


def _cmd_episode(args: argparse.Namespace, scenario: Scenario) -> int:
    from hdagap_bringup.episode import episode_seed, run_episode

    name = f"seed {args.seed}"
    seed = args.seed
    if args.index is not None:
        if args.index < 0:
            raise ParameterError("bringup", "--index", f"must be >= 0, got {args.index}")
        name, seed = (
            f"bench --seed {args.seed} episode {args.index}",
            episode_seed(args.seed, args.index),
        )
    params = bench_policy_params(scenario, args.mode, args.params)
    result = run_episode(scenario, seed, params, oracle_tracks=args.oracle_tracks)
    print(
        f"{scenario.name} {name}: {result.outcome}{_failure_text(result.failure_mode)} after "
        f"{result.steps} steps ({result.time_s:.1f} s sim)"
        f"{_recording_text(result.recording_start_s)}, "
        f"min clearance {result.min_clearance_m:.4f} m{_hit_text(result.hit_agent_id)}"
    )
    return 0 if result.outcome == "success" else 1


def _failure_text(failure_mode: str | None) -> str:
    """`` (converging_trap)`` after a failure's outcome; nothing for a success."""
    return f" ({failure_mode})" if failure_mode else ""


def _recording_text(recording_start_s: float | None) -> str:
    """Where in the recording a recorded crowd's episode began; nothing for a random crowd."""
    if recording_start_s is None:
        return ""
    return f", from {recording_start_s:.1f} s of the recording"


def _hit_text(hit_agent_id: int | None) -> str:
    """The agent a collision hit; nothing for any other outcome."""
    return f", hit agent {hit_agent_id}" if hit_agent_id is not None else ""


def _cmd_plot(args: argparse.Namespace) -> int:
    import json

    from mcap.exceptions import McapError

    from hdagap_bringup.plot import plot_benchmark, plot_run, read_run

    mcaps = [p for p in args.inputs if p.suffix == ".mcap"]
    try:
        if mcaps:
            if len(args.inputs) != 1:
                raise ValueError("plot one recording at a time (or only bench JSON reports)")
            if args.snapshot_period <= 0:
                raise ValueError("--snapshot-period must be > 0")
            plot_run(read_run(mcaps[0]), args.output, args.snapshot_period)
        else:
            plot_benchmark([json.loads(p.read_text()) for p in args.inputs], args.output)
    except (OSError, ValueError, McapError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_CONFIG
    print(f"wrote {args.output}")
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    try:
        result = compare_reports(
            load_side(args.before, args.before_mode), load_side(args.after, args.after_mode)
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_CONFIG
    if args.json:
        write_json(args.json, result)
    print(format_comparison(result))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv = ["run", *argv]
    args = parser.parse_args(argv)
    try:
        if args.command in ("run", "robot", "replay"):
            _check_domain_id(args)
        if args.command == "robot":
            return _cmd_robot(args)
        if args.command == "replay":
            return _cmd_replay(args)
        if args.command == "plot":
            return _cmd_plot(args)
        if args.command == "recover":
            return _cmd_recover(args)
        if args.command == "compare":
            return _cmd_compare(args)
        scenario = _scenario_from(args)
        if args.command == "bench":
            return _cmd_bench(args, scenario, argv)
        if args.command == "episode":
            return _cmd_episode(args, scenario)
        return _cmd_run(args, scenario)
    except ParameterError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_CONFIG
