#!/usr/bin/env python
"""Soak test of the node graph: one long simulated episode, faster than real time, watching
every node's memory and the scan -> ``/cmd_vel`` latency (not a CI test; minutes of wall time).

    nice python scripts/soak.py --sim-minutes 20 --rate 5 --json soak.json

The episode is paper-20's crowd stretched along a corridor: the field is as wide as the paper's
(1.9 m) and long enough that the robot, at its top speed, cannot reach the goal box at the far
end within ``--sim-minutes``; the agent count keeps the paper-20 density (agents per square metre).
A contact with an agent does not end the episode here (``scenario.collision_distance_m: 0``): a
soak measures resources and timing, not outcomes. So the episode always ends on its timeout,
after exactly ``--sim-minutes`` of simulated time, with every node running all the way.

Sampled every ``--sample-s`` wall seconds from ``/proc``: the resident set (``VmRSS``) of the
orchestrator and of each node process. Reported per node: RSS at the end of the warm-up
(``--warmup-s`` of simulated time: imports, first plans, caches) and at the end of the episode.
The latency samples (the simulator's, one per answered step, in step order) are cut into windows
of ``--window-s`` simulated seconds, each with its p50 and p99.

Everything is recorded (the recorder is one of the processes watched); the recording, the log and
the parameters are deleted afterwards unless ``--keep DIR``.

Bounds (exit code 1 if one is violated, 2 for bad arguments, 3 if the run itself failed):

* memory: no process grows by more than ``--max-growth-frac`` (20 %) of its warm-up RSS nor
  by more than ``--max-growth-mib`` (30 MiB) between the end of the warm-up and the end;
* latency: the median of the windows' p99 over the last third of the run is at most
  ``--max-latency-ratio`` (2) times that over the first third (no upward trend beyond the noise
  of a shared machine).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hdagap_bringup.graph import NODES
from hdagap_bringup.mcap_io import Recording
from hdagap_bringup.orchestrator import child_processes
from hdagap_sim.scenarios import get_scenario

STATUS_TIME = re.compile(r"\| t\s+([0-9.]+) s \|")
MODULE_TO_NODE = {spec.module: name for name, spec in NODES.items()}
KIB = 1024


def soak_parameters(sim_s: float) -> tuple[dict[str, Any], int]:
    """The simulator's section of the soak's parameter file, and its agent count."""
    paper = get_scenario("paper-20")
    width = paper.field_x_m[1] - paper.field_x_m[0]
    paper_area = width * (paper.field_y_m[1] - paper.field_y_m[0])
    # Out of reach: 10 % more than the robot can drive at top speed, plus the start's offset.
    length = 1.1 * paper.v_max_mps * sim_s + 1.0
    y_low = paper.field_y_m[0]
    y_high = y_low + length
    n_agents = round(paper.n_agents * width * length / paper_area)
    scenario = {
        "n_agents": n_agents,
        "max_steps": round(sim_s / paper.dt_s),
        "field_y_m": [y_low, y_high],
        "goal_box_y_m": [y_high - 0.1, y_high],
        "collision_distance_m": 0.0,
    }
    return {"sim": {"ros__parameters": {"scenario": scenario}}}, n_agents


def children(pid: int) -> dict[int, str]:
    """Node processes of the orchestrator ``pid``: pid -> node name."""
    found = {}
    for child, argv in child_processes(pid).items():
        if "-m" in argv[:-1]:
            module = argv[argv.index("-m") + 1]
            found[child] = MODULE_TO_NODE.get(module, module)
    return found


def rss_kib(pid: int) -> int | None:
    try:
        for line in (Path("/proc") / str(pid) / "status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


class StatusReader(threading.Thread):
    """Reads the orchestrator's status lines and keeps the latest simulated time."""

    def __init__(self, stream: Any, log: Path) -> None:
        super().__init__(daemon=True)
        self.stream = stream
        self.log = log
        self.sim_time_s = 0.0

    def run(self) -> None:
        with self.log.open("w") as out:
            for line in self.stream:
                out.write(line)
                out.flush()
                match = STATUS_TIME.search(line)
                if match:
                    self.sim_time_s = float(match.group(1))


def windows(latency_s: list[float], steps_per_window: int) -> list[dict[str, float]]:
    out = []
    for start in range(0, len(latency_s) - steps_per_window + 1, steps_per_window):
        chunk = 1e3 * np.asarray(latency_s[start : start + steps_per_window])
        out.append(
            {
                "first_sample": start,
                "p50_ms": round(float(np.percentile(chunk, 50)), 2),
                "p99_ms": round(float(np.percentile(chunk, 99)), 2),
            }
        )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sim-minutes", type=float, default=20.0, help="episode length, min")
    parser.add_argument("--rate", type=float, default=5.0, help="real-time factor (> 1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--warmup-s", type=float, default=60.0, help="simulated warm-up, s")
    parser.add_argument("--window-s", type=float, default=60.0, help="latency window, sim s")
    parser.add_argument("--sample-s", type=float, default=1.0, help="RSS sampling period, s")
    parser.add_argument("--max-growth-frac", type=float, default=0.20)
    parser.add_argument("--max-growth-mib", type=float, default=30.0)
    parser.add_argument("--max-latency-ratio", type=float, default=2.0)
    parser.add_argument(
        "--keep", type=Path, help="a new folder for the run, its log and parameters (else deleted)"
    )
    parser.add_argument("--json", type=Path, help="write the report here")
    args = parser.parse_args(argv)
    sim_s = 60.0 * args.sim_minutes
    if (
        not (args.rate > 1 and math.isfinite(args.rate))
        or sim_s < 10 * 60
        or args.warmup_s >= sim_s / 2
    ):
        print(
            "error: --rate must be > 1, --sim-minutes >= 10, --warmup-s < half of it",
            file=sys.stderr,
        )
        return 2

    work = args.keep or Path(tempfile.mkdtemp(prefix="hdagap-soak-"))
    if args.keep is not None and args.keep.exists():
        print(f"error: --keep {args.keep} exists", file=sys.stderr)
        return 2
    work.mkdir(parents=True, exist_ok=True)
    section, n_agents = soak_parameters(sim_s)
    params = work / "soak.yaml"
    params.write_text(yaml.safe_dump(section))
    run_dir = work / "run"
    command = [
        sys.executable, "-m", "hdagap_bringup", "run",
        "--rate", str(args.rate), "--seed", str(args.seed), "--params", str(params),
        "--record", str(run_dir / "run.mcap"),
        "--runs-dir", str(work / "runs"),
    ]  # fmt: skip
    print(
        f"soak: {n_agents} agents, {sim_s:.0f} s simulated at x{args.rate:g}: {' '.join(command)}"
    )
    t0 = time.monotonic()
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    reader = StatusReader(process.stdout, work / "bringup.log")
    reader.start()
    samples: list[dict[str, Any]] = []
    names: dict[int, str] = {}
    try:
        while process.poll() is None:
            names.update(children(process.pid))
            rss = {name: rss_kib(pid) for pid, name in names.items()}
            rss["bringup"] = rss_kib(process.pid)
            samples.append(
                {
                    "wall_s": round(time.monotonic() - t0, 1),
                    "sim_s": reader.sim_time_s,
                    "rss_kib": {k: v for k, v in rss.items() if v is not None},
                }
            )
            time.sleep(args.sample_s)
    except KeyboardInterrupt:
        process.send_signal(signal.SIGINT)
        process.wait()
    reader.join(timeout=5)
    wall_s = time.monotonic() - t0
    try:
        result = json.loads((run_dir / "result.json").read_text())
    except OSError:
        result = None
    if result is None or process.returncode not in (0, 1):
        print(f"error: the run failed (exit {process.returncode}); log {work / 'bringup.log'}")
        return 3

    report = evaluate(args, samples, result, sim_s, wall_s, n_agents, command)
    recording = Recording(run_dir / "run.mcap")
    report["recording"] = {
        "complete": recording.complete,
        "bytes": recording.recovered_bytes,
        "messages": recording.message_counts,
    }
    print_report(report)
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    return 1 if report["violations"] else 0


def evaluate(
    args: argparse.Namespace,
    samples: list[dict[str, Any]],
    result: dict[str, Any],
    sim_s: float,
    wall_s: float,
    n_agents: int,
    command: list[str],
) -> dict[str, Any]:
    violations = []
    # From the end of the warm-up to the last sample with every process still running (the
    # shutdown comes after it).
    after_warmup = [s for s in samples if s["sim_s"] >= args.warmup_s] or samples
    start = after_warmup[0]
    end = [s for s in after_warmup if set(s["rss_kib"]) >= set(start["rss_kib"])][-1]
    memory = {}
    for name in sorted(start["rss_kib"]):
        first, last = start["rss_kib"][name], end["rss_kib"][name]
        growth_mib = (last - first) / KIB
        frac = (last - first) / first
        memory[name] = {
            "start_mib": round(first / KIB, 1),
            "end_mib": round(last / KIB, 1),
            "growth_mib": round(growth_mib, 1),
            "growth_pct": round(100 * frac, 1),
        }
        if frac > args.max_growth_frac or growth_mib > args.max_growth_mib:
            violations.append(
                f"{name}: RSS grew {growth_mib:.1f} MiB ({100 * frac:.1f} %) over the run"
            )
    steps_per_window = max(1, round(args.window_s / 0.1))
    latency = windows(result["latency_s"], steps_per_window)
    p99 = [w["p99_ms"] for w in latency]
    third = max(1, len(p99) // 3)
    early, late = float(np.median(p99[:third])), float(np.median(p99[-third:]))
    if late > args.max_latency_ratio * early:
        violations.append(
            f"latency p99 trends up: median {late:.1f} ms in the last third of the windows, "
            f"{early:.1f} ms in the first"
        )
    all_ms = 1e3 * np.asarray(result["latency_s"])
    return {
        "command": command,
        "agents": n_agents,
        "outcome": result["outcome"],
        "steps": result["steps"],
        "sim_s": result["time_s"],
        "wall_s": round(wall_s, 1),
        "real_time_factor_achieved": round(result["time_s"] / max(result["wall_s"], 1e-9), 2),
        "memory": memory,
        "memory_window_sim_s": [start["sim_s"], end["sim_s"]],
        "latency_ms": {
            "p50": round(float(np.percentile(all_ms, 50)), 2),
            "p99": round(float(np.percentile(all_ms, 99)), 2),
            "n": len(all_ms),
            "windows": latency,
            "p99_first_third_median": early,
            "p99_last_third_median": late,
        },
        "bounds": {
            "max_growth_frac": args.max_growth_frac,
            "max_growth_mib": args.max_growth_mib,
            "max_latency_ratio": args.max_latency_ratio,
        },
        "violations": violations,
        "samples": samples,
    }


def print_report(report: dict[str, Any]) -> None:
    print(
        f"{report['outcome']} after {report['steps']} steps: {report['sim_s']:.0f} s simulated in "
        f"{report['wall_s']:.0f} s wall (x{report['real_time_factor_achieved']}), "
        f"{report['agents']} agents"
    )
    window = report["memory_window_sim_s"]
    print(f"RSS from t = {window[0]:.0f} s to t = {window[1]:.0f} s (simulated):")
    for name, m in report["memory"].items():
        print(
            f"  {name:12s} {m['start_mib']:7.1f} -> {m['end_mib']:7.1f} MiB "
            f"({m['growth_mib']:+.1f} MiB, {m['growth_pct']:+.1f} %)"
        )
    lat = report["latency_ms"]
    print(f"scan -> /cmd_vel: p50 {lat['p50']} ms, p99 {lat['p99']} ms over {lat['n']} steps")
    print("  p99 per window: " + ", ".join(f"{w['p99_ms']:.1f}" for w in lat["windows"]) + " ms")
    rec = report["recording"]
    print(
        f"recording: closed {rec['complete']}, {rec['bytes'] / 2**20:.1f} MiB, "
        f"{sum(rec['messages'].values())} messages"
    )
    for violation in report["violations"]:
        print(f"VIOLATED: {violation}")
    if not report["violations"]:
        print("within bounds")


if __name__ == "__main__":
    raise SystemExit(main())
