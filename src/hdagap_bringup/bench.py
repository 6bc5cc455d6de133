"""In-process benchmark: many lockstep episodes per mode, aggregated like the paper's tables.

Episode ``i`` of a run seeded ``s`` uses :func:`~hdagap_bringup.episode.episode_seed` ``(s, i)``,
and planning latency is modelled in control steps, so on one machine the outcomes depend on the
command line only, never on ``--workers`` or machine load (across CPUs, see
:func:`machine_description`). Compute times are measured, and are the only numbers that vary
between runs.

Policies: hdagap's ablations (:data:`~hdagap_planner.planner.MODES`: ``sgap`` — the static-gap
planner — ``dagap``, ``dagap_cfs``, ``full``) and the peers (:data:`~hdagap_bringup.peers.PEERS`:
``orca``, ``ssa_only``). ``all`` runs every policy, ``ablations`` hdagap's four only.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import platform
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from hdagap_bringup.compare import (
    BLOCK_S,
    OUTCOMES,
    format_interval,
    outcome_block_intervals,
    outcome_intervals,
)
from hdagap_bringup.episode import episode_seed, run_episode
from hdagap_bringup.failures import FAILURE_MODES, format_people_hit, people_hit
from hdagap_bringup.jsonio import strict_json
from hdagap_bringup.peers import PEERS, PeerParams
from hdagap_bringup.stack import TIMED_MODULES, StackParams
from hdagap_planner.planner import MODES
from hdagap_sim.scenarios import Scenario

POLICIES = (*MODES, *PEERS)
"""Every policy the benchmark runs: hdagap's ablations, then the peers."""
MODE_SETS = {"all": POLICIES, "ablations": MODES}
"""``--mode`` values that run several policies."""


def default_params(scenario: Scenario, mode: str) -> StackParams | PeerParams:
    """A policy's parameters for a scenario: hdagap's stack for an ablation, else a peer's."""
    if mode in PEERS:
        return PeerParams.for_scenario(scenario, mode)
    return StackParams.for_scenario(scenario, mode)


@dataclass(frozen=True)
class _Task:
    scenario: Scenario
    mode: str
    index: int
    seed: int
    params: StackParams | PeerParams
    oracle_tracks: str = "none"


def _run_task(task: _Task) -> tuple[str, int, dict[str, Any], dict[str, list[float]]]:
    result = run_episode(
        task.scenario,
        episode_seed(task.seed, task.index),
        task.params,
        oracle_tracks=task.oracle_tracks,
    )
    summary = result.summary()
    summary["index"] = task.index
    return task.mode, task.index, summary, result.timings_s


def _percentiles_ms(samples: Sequence[float]) -> dict[str, float | None]:
    if not samples:
        return {"median": None, "p99": None, "n": 0}
    arr = 1e3 * np.asarray(samples)
    return {
        "median": round(float(np.median(arr)), 4),
        "p99": round(float(np.percentile(arr, 99)), 4),
        "n": len(arr),
    }


def aggregate(episodes: list[dict[str, Any]], timings: dict[str, list[float]]) -> dict[str, Any]:
    """Rates, steps, separation, compute times and counters over one mode's episodes."""
    n = len(episodes)
    outcomes = [e["outcome"] for e in episodes]
    success_steps = [e["steps"] for e in episodes if e["outcome"] == "success"]
    success_times = [e["time_s"] for e in episodes if e["outcome"] == "success"]
    clearances = [e["min_clearance_m"] for e in episodes]
    counters: dict[str, int] = {}
    for e in episodes:
        for k, v in e["counters"].items():
            counters[k] = counters.get(k, 0) + v
    report: dict[str, Any] = {"episodes": n}
    for o in OUTCOMES:
        report[f"{o}_rate"] = outcomes.count(o) / n if n else 0.0
    report.update(outcome_intervals(outcomes))
    report.update(outcome_block_intervals(episodes) or {})
    report["mean_steps_success"] = float(np.mean(success_steps)) if success_steps else None
    report["mean_time_to_goal_s"] = float(np.mean(success_times)) if success_times else None
    report["min_separation"] = float(np.median(clearances)) if clearances else None
    report["min_separation_worst"] = float(np.min(clearances)) if clearances else None
    # hdagap's modules always (empty for a peer), then whatever else a policy timed (``orca``).
    modules = (*TIMED_MODULES, *sorted(set(timings) - set(TIMED_MODULES)))
    report["timing_ms"] = {m: _percentiles_ms(timings.get(m, [])) for m in modules}
    report["counters"] = dict(sorted(counters.items()))
    report["failure_modes"] = {
        o: {
            m: sum(e["outcome"] == o and e.get("failure_mode") == m for e in episodes)
            for m in FAILURE_MODES
        }
        for o in ("collision", "timeout")
    }
    hit = people_hit(episodes)
    if hit is not None:
        report["people_hit"] = hit
    per_episode_keys = (
        "index",
        "seed",
        "outcome",
        "steps",
        "min_clearance_m",
        "failure_mode",
        "hit_agent_id",
        "recording_start_s",
    )
    report["per_episode"] = sorted(
        ({k: e.get(k) for k in per_episode_keys} for e in episodes),
        key=lambda e: e["index"],
    )
    return report


def run_benchmark(
    scenario: Scenario,
    modes: Iterable[str],
    episodes: int,
    seed: int,
    workers: int = 1,
    progress: bool = True,
    stack_params: Mapping[str, StackParams | PeerParams] | None = None,
    oracle_tracks: str = "none",
) -> dict[str, dict[str, Any]]:
    """Run ``episodes`` episodes per mode (any of ``POLICIES``); one aggregated report per mode.

    ``stack_params`` maps a mode to its parameters; by default :func:`default_params`.
    ``oracle_tracks`` gives every policy ground-truth tracks (:mod:`hdagap_bringup.oracle`).
    """
    modes = list(modes)
    chosen = {m: (stack_params or {}).get(m) or default_params(scenario, m) for m in modes}
    tasks = [
        _Task(scenario, m, i, seed, chosen[m], oracle_tracks)
        for m in modes
        for i in range(episodes)
    ]
    per_mode: dict[str, list[dict[str, Any]]] = {m: [] for m in modes}
    timings: dict[str, dict[str, list[float]]] = {m: {} for m in modes}
    bar = tqdm(total=len(tasks), desc=f"{scenario.name}", unit="ep", disable=not progress)
    counts = {o: 0 for o in OUTCOMES}

    def collect(item: tuple[str, int, dict[str, Any], dict[str, list[float]]]) -> None:
        mode, _, summary, times = item
        per_mode[mode].append(summary)
        for k, v in times.items():
            timings[mode].setdefault(k, []).extend(v)
        counts[summary["outcome"]] += 1
        bar.set_postfix(counts, refresh=False)
        bar.update()

    if workers <= 1:
        for task in tasks:
            collect(_run_task(task))
    else:
        # One BLAS thread per worker: the work is many small arrays, and the cores are the workers'.
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            for item in pool.imap_unordered(_run_task, tasks):
                collect(item)
    bar.close()
    return {
        m: {**aggregate(per_mode[m], timings[m]), "oracle_tracks": oracle_tracks} for m in modes
    }


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def markdown_table(scenario: Scenario, reports: dict[str, dict[str, Any]]) -> str:
    """Outcomes per mode, shaped like the paper's tables I and II, plus compute times.

    The planning column is hdagap's ``plan_total``, or for ``orca`` its per-step ORCA solve.
    """
    crowd = f"{scenario.n_agents} agents" if scenario.crowd == "random" else "recorded people"
    partial = scenario.fov_rad < 2 * math.pi - 1e-9
    fov = f", {math.degrees(scenario.fov_rad):g} deg lidar" if partial else ""
    oracles = {r.get("oracle_tracks", "none") for r in reports.values()} - {"none"}
    oracle = "".join(f", ground-truth tracks `--oracle-tracks {o}`" for o in sorted(oracles))
    lines = [
        f"Scenario `{scenario.name}` ({crowd}, {scenario.robot_model} robot{fov}{oracle})",
        "",
        "| mode | episodes | success (95 % CI) | collision | timeout | mean steps (success) "
        "| min separation (median) | plan_total ms (median / p99) | ssa ms (median) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for mode, r in reports.items():
        steps = f"{r['mean_steps_success']:.0f}" if r["mean_steps_success"] is not None else "-"
        sep = f"{r['min_separation']:.4f} m" if r["min_separation"] is not None else "-"
        plan = r["timing_ms"]["plan_total"]
        ssa = r["timing_ms"]["ssa"]
        plan_s = f"{plan['median']:.2f} / {plan['p99']:.2f}" if plan["median"] is not None else "-"
        orca = r["timing_ms"].get("orca")
        if orca is not None and orca["median"] is not None:
            plan_s = f"{orca['median']:.2f} / {orca['p99']:.2f} (orca)"
        ssa_s = f"{ssa['median']:.3f}" if ssa["median"] is not None else "-"
        lines.append(
            f"| {mode} | {r['episodes']} | {_pct(r['success_rate'])}{_interval(r)} "
            f"| {_pct(r['collision_rate'])} "
            f"| {_pct(r['timeout_rate'])} | {steps} | {sep} | {plan_s} | {ssa_s} |"
        )
    failures = [
        f"{mode}: {_failure_summary(r)}" for mode, r in reports.items() if "failure_modes" in r
    ]
    if any(not f.endswith(": none") for f in failures):
        lines += ["", "Failure modes (see `hdagap_bringup.failures`): " + "; ".join(failures)]
    hit = [
        f"{mode}: {format_people_hit(r['people_hit'])}"
        for mode, r in reports.items()
        if r.get("people_hit")
    ]
    if hit:
        lines += [
            "",
            "People hit (the recording's person ids; collisions in brackets where more than "
            "one): " + "; ".join(hit),
        ]
    blocks = [
        f"{mode}: success {format_interval(r['success_block_ci95'])}, "
        f"collision {format_interval(r['collision_block_ci95'])}"
        for mode, r in reports.items()
        if "success_block_ci95" in r
    ]
    if blocks:
        lines += [
            "",
            f"95 % intervals resampling {BLOCK_S:g} s blocks of the recording (episodes that "
            "start close together replay the same people): " + "; ".join(blocks),
        ]
    return "\n".join(lines)


def _interval(report: dict[str, Any]) -> str:
    ci = report.get("success_ci95")
    return f" [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]" if ci else ""


def _failure_summary(report: dict[str, Any]) -> str:
    parts = [
        f"{outcome} {mode} {count}"
        for outcome, modes in report["failure_modes"].items()
        for mode, count in modes.items()
        if count
    ]
    return ", ".join(parts) or "none"


def machine_description() -> dict[str, Any]:
    """What the outcomes can depend on besides the command line: the same command gives the same
    outcomes on one machine, but numpy picks its SIMD kernels (e.g. AVX2 or AVX-512) for the CPU
    at run time, and their last-bit differences grow in the closed loop into other trajectories.
    """
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": _processor_name(),
        "cpus": os.cpu_count(),
        "numpy": np.__version__,
        "numpy_simd": [f for f in __cpu_dispatch__ if __cpu_features__.get(f)],
    }


def _processor_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def build_report(
    scenario: Scenario,
    reports: dict[str, dict[str, Any]],
    seed: int,
    command: list[str],
) -> dict[str, Any]:
    """The JSON document: one mode flat at the top level, several under ``modes``."""
    header: dict[str, Any] = {
        "scenario": scenario.name,
        "scenario_params": {k: v for k, v in scenario.__dict__.items()},
        "seed": seed,
        "command": " ".join(command),
        "machine": machine_description(),
    }
    if len(reports) == 1:
        ((mode, report),) = reports.items()
        return {**header, "mode": mode, **report}
    return {**header, "modes": reports}


def write_json(path: Path, document: dict[str, Any]) -> None:
    """Write a report as strict JSON: a value that is not finite (a clearance of an episode in
    which no agent ever came near: infinite) is ``null``, which every JSON reader takes, where
    Python's default ``Infinity`` is not JSON."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(strict_json(document, indent=2) + "\n")
