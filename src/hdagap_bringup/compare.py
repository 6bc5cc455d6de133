"""How sure a benchmark's rates are, and whether a change moved them: intervals and paired tests.

A rate from 100 episodes is uncertain by several points (95 successes: 89-98 % at 95 %
confidence), and a change to the stack moves many episodes both ways (trajectories diverge), so
two reports can differ by a few episodes by chance alone. Two tools answer that:

* :func:`rate_interval`: the Wilson score interval of a rate (``*_ci95`` in every report);
* :func:`compare_reports`: two sets of reports on the *same* episodes (scenario and episode
  seeds), paired episode by episode. It counts the episodes whose outcome changed and runs the
  exact McNemar test on them: under "the change does nothing", an episode that changed is as
  likely to have got better as worse, so the number that got better is Binomial(changed, 1/2).
  Pairing is what makes it sharp: the episodes both sides succeed or fail in carry no
  information about the difference and do not dilute it.

Both treat episodes as independent trials. Those of a recorded crowd are not: they replay
overlapping stretches of one recording, and episodes that start a few seconds apart meet the same
people, so one hard encounter fails several of them. For recorded crowds
:func:`block_interval` therefore also resamples whole blocks of the recording (``BLOCK_S``
seconds by where each episode starts; a cluster bootstrap, ``scipy.stats.bootstrap``): the
``*_block_ci95`` of each report and side, and in a comparison the interval of the change.

Pure (numpy, scipy), no ROS.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import binomtest, bootstrap

from hdagap_bringup.failures import format_people_hit, of_recorded_crowd, people_hit

OUTCOMES = ("success", "collision", "timeout")
CONFIDENCE = 0.95
BLOCK_S = 30.0
"""Length of the recording blocks :func:`block_interval` resamples, s. An ETH or Hotel crossing
takes 10-15 s, so episodes that start more than one block apart rarely meet the same people; on
eth's 2400 episodes of seeds 0-23, blocks of 10 to 60 s give about the same interval."""
BOOTSTRAP_RESAMPLES = 4000
BOOTSTRAP_SEED = 0
"""The block bootstrap is seeded: the same reports give the same intervals."""


def rate_interval(count: int, n: int, confidence: float = CONFIDENCE) -> list[float] | None:
    """Wilson score interval ``[low, high]`` of the rate ``count / n``; ``None`` for ``n == 0``."""
    if n == 0:
        return None
    if not 0 <= count <= n:
        raise ValueError(f"count {count} outside 0..{n}")
    ci = binomtest(count, n).proportion_ci(confidence_level=confidence, method="wilson")
    return [round(float(ci.low), 4), round(float(ci.high), 4)]


def outcome_intervals(outcomes: Sequence[str]) -> dict[str, list[float] | None]:
    """``{"success_ci95": [lo, hi], ...}`` for a mode's episode outcomes."""
    n = len(outcomes)
    return {f"{o}_ci95": rate_interval(list(outcomes).count(o), n) for o in OUTCOMES}


def block_interval(
    starts_s: Sequence[float],
    values: Sequence[float],
    *,
    block_s: float = BLOCK_S,
    confidence: float = CONFIDENCE,
) -> list[float] | None:
    """Interval of the mean of per-episode ``values`` when episodes that start in the same
    ``block_s`` of a recording (``starts_s``, the recording's clock) are not independent.

    The episodes are grouped into blocks, and the blocks (their sums and episode counts) are
    resampled with replacement, the mean taken over the episodes drawn: a percentile cluster
    bootstrap (``scipy.stats.bootstrap``, seeded, ``BOOTSTRAP_RESAMPLES`` resamples). ``values``
    are 1 / 0 for a rate, or an after-minus-before difference of a paired comparison.

    Returns:
        ``[low, high]``, or ``None`` with fewer than two blocks (nothing to resample).

    Raises:
        ValueError: ``starts_s`` and ``values`` of different lengths, or ``block_s <= 0``.
    """
    starts = np.asarray(starts_s, dtype=float)
    vals = np.asarray(values, dtype=float)
    if starts.shape != vals.shape:
        raise ValueError(f"{len(starts)} start times for {len(vals)} values")
    if not block_s > 0:
        raise ValueError(f"block_s must be > 0, got {block_s}")
    _, block = np.unique(np.floor(starts / block_s), return_inverse=True)
    if len(starts) == 0 or block.max() == 0:
        return None
    sums = np.bincount(block, weights=vals)
    counts = np.bincount(block).astype(float)
    ci = bootstrap(
        (sums, counts),
        lambda s, n, axis=-1: s.sum(axis=axis) / n.sum(axis=axis),
        paired=True,
        vectorized=True,
        method="percentile",
        confidence_level=confidence,
        n_resamples=BOOTSTRAP_RESAMPLES,
        random_state=np.random.default_rng(BOOTSTRAP_SEED),
    ).confidence_interval
    return [round(float(ci.low), 4), round(float(ci.high), 4)]


def outcome_block_intervals(
    episodes: Sequence[dict[str, Any]],
) -> dict[str, list[float] | None] | None:
    """``{"success_block_ci95": [lo, hi], ...}`` of a recorded crowd's episode records
    (``outcome``, ``recording_start_s``); ``None`` when they are not a recorded crowd's."""
    if not of_recorded_crowd(episodes):
        return None
    starts = [e["recording_start_s"] for e in episodes]
    return {
        f"{o}_block_ci95": block_interval(starts, [e["outcome"] == o for e in episodes])
        for o in OUTCOMES
    }


def mcnemar_p(gained: int, lost: int) -> float:
    """Two-sided exact McNemar p-value: ``gained`` vs ``lost`` among the discordant pairs."""
    changed = gained + lost
    return 1.0 if changed == 0 else float(binomtest(gained, changed, 0.5).pvalue)


@dataclass(frozen=True)
class Side:
    """One side of a comparison: the episodes of one policy over one or more reports."""

    label: str
    scenario: str
    episodes: dict[tuple[str, int], dict[str, Any]]
    """Keyed by (scenario, episode seed); every per-episode record of the reports."""
    report_seeds: tuple[int, ...]
    machines: tuple[str, ...]
    scenario_params: dict[str, Any]


def _mode_report(document: dict[str, Any], mode: str | None, path: Path) -> tuple[str, dict]:
    if "modes" in document:
        modes = document["modes"]
        if mode is None:
            raise ValueError(f"{path} holds modes {', '.join(modes)}: choose one (--*-mode)")
        if mode not in modes:
            raise ValueError(f"{path} has no mode {mode!r} (it has {', '.join(modes)})")
        if "per_episode" not in modes[mode]:
            raise ValueError(f"{path}: mode {mode!r} has no per_episode records")
        return mode, modes[mode]
    if "per_episode" not in document:
        raise ValueError(f"{path} is not a benchmark report (no per_episode)")
    if mode is not None and document.get("mode") != mode:
        raise ValueError(f"{path} is mode {document.get('mode')!r}, not {mode!r}")
    return document.get("mode", "?"), document


_UNKNOWN = "?"
"""What :func:`_machine` writes for a field a report does not record."""


def _machine(document: dict[str, Any]) -> str:
    m = document.get("machine") or {}
    simd = ",".join(m.get("numpy_simd") or []) or _UNKNOWN
    return f"{m.get('processor', _UNKNOWN)} (numpy {m.get('numpy', _UNKNOWN)}, SIMD {simd})"


def load_side(paths: Sequence[Path], mode: str | None = None) -> Side:
    """Read benchmark JSON reports into one :class:`Side`.

    Raises:
        ValueError: an unreadable or non-benchmark file, a missing or ambiguous mode, reports of
            different scenarios, scenario parameters or policies, or an episode in two of them.
    """
    if not paths:
        raise ValueError("no reports given")
    episodes: dict[tuple[str, int], dict[str, Any]] = {}
    scenarios, modes, seeds, machines = set(), set(), [], []
    params: dict[str, Any] | None = None
    for path in paths:
        try:
            document = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"cannot read {path}: {exc}") from None
        name, report = _mode_report(document, mode, Path(path))
        scenario = document.get("scenario", "?")
        scenarios.add(scenario)
        modes.add(name)
        seeds.append(document.get("seed"))
        machines.append(_machine(document))
        if params is not None and document.get("scenario_params", {}) != params:
            raise ValueError(f"{path}: other scenario parameters than the side's first report")
        params = document.get("scenario_params", {})
        for e in report["per_episode"]:
            key = (scenario, int(e["seed"]))
            if key in episodes:
                raise ValueError(f"{path}: episode seed {key[1]} of {scenario} is in two reports")
            episodes[key] = {**e, "report": str(path), "report_seed": document.get("seed")}
    if len(scenarios) > 1 or len(modes) > 1:
        raise ValueError(
            f"one side must be one scenario and policy, got scenarios {sorted(scenarios)} and "
            f"modes {sorted(modes)}"
        )
    return Side(
        label=modes.pop(),
        scenario=scenarios.pop(),
        episodes=episodes,
        report_seeds=tuple(seeds),
        machines=tuple(dict.fromkeys(machines)),
        scenario_params=params or {},
    )


def _order(e: dict[str, Any]) -> tuple[int, int]:
    return (-1 if e["report_seed"] is None else e["report_seed"], e["index"])


def _episode_name(e: dict[str, Any]) -> str:
    return f"{e['report_seed']}#{e['index']}"


def compare_reports(before: Side, after: Side) -> dict[str, Any]:
    """Pair two sides episode by episode and test whether the outcomes moved.

    Returns a JSON-ready dict: ``episodes``, per side its rates with ``*_ci95``, ``transitions``
    (``{before_outcome: {after_outcome: count}}``), and per outcome ``gained`` / ``lost`` (the
    episodes that became / stopped being that outcome, as ``"reportseed#index"``) with the exact
    McNemar ``p_value``, plus ``notes`` on anything that weakens the pairing. For a recorded
    crowd also each side's ``*_block_ci95`` and each outcome's ``change_block_ci95`` (the
    after-minus-before rate; :func:`block_interval`).

    Raises:
        ValueError: the sides are not the same episodes (different scenarios, or an episode on
            one side only).
    """
    if before.scenario != after.scenario:
        raise ValueError(f"not paired: scenario {before.scenario} against {after.scenario}")
    only_before = sorted(set(before.episodes) - set(after.episodes))
    only_after = sorted(set(after.episodes) - set(before.episodes))
    if only_before or only_after:
        raise ValueError(
            "not paired: episodes on one side only "
            f"({len(only_before)} before only, {len(only_after)} after only; "
            "run both with the same --scenario, --seed and --episodes)"
        )
    keys = sorted(before.episodes, key=lambda k: _order(before.episodes[k]))
    pairs = [
        (before.episodes[key]["outcome"], after.episodes[key]["outcome"], before.episodes[key])
        for key in keys
    ]
    recorded_starts = [
        before.episodes[k].get("recording_start_s", after.episodes[k].get("recording_start_s"))
        for k in keys
    ]
    # Where each episode starts in the recording: only a recorded crowd's episodes have one.
    known_starts = [float(t) for t in recorded_starts if t is not None]
    starts = known_starts if known_starts and len(known_starts) == len(keys) else None
    n = len(pairs)
    transitions = {o: {p: 0 for p in OUTCOMES} for o in OUTCOMES}
    for b, a, _ in pairs:
        transitions[b][a] += 1
    result: dict[str, Any] = {
        "scenario": before.scenario,
        "episodes": n,
        "report_seeds": sorted({s for s in before.report_seeds if s is not None}),
        "before": _side_summary(before, [b for b, _, _ in pairs]),
        "after": _side_summary(after, [a for _, a, _ in pairs]),
        "transitions": transitions,
        "tests": {},
        "notes": _notes(before, after),
    }
    for outcome in OUTCOMES:
        gained = [_episode_name(e) for b, a, e in pairs if a == outcome and b != outcome]
        lost = [_episode_name(e) for b, a, e in pairs if b == outcome and a != outcome]
        result["tests"][outcome] = {
            "gained": gained,
            "lost": lost,
            "net": len(gained) - len(lost),
            "p_value": round(mcnemar_p(len(gained), len(lost)), 4),
        }
        if starts is not None:
            change = [float(a == outcome) - float(b == outcome) for b, a, _ in pairs]
            result["tests"][outcome]["change_block_ci95"] = block_interval(starts, change)
            # Both sides' intervals from the same start times: a side from before the reports
            # recorded them is the same episodes as the other.
            for label, column in (("before", 0), ("after", 1)):
                hits = [pair[column] == outcome for pair in pairs]
                result[label][f"{outcome}_block_ci95"] = block_interval(starts, hits)
    return result


def _side_summary(side: Side, outcomes: list[str]) -> dict[str, Any]:
    n = len(outcomes)
    summary: dict[str, Any] = {"policy": side.label, "machines": list(side.machines)}
    for o in OUTCOMES:
        summary[f"{o}_rate"] = outcomes.count(o) / n if n else 0.0
    summary.update(outcome_intervals(outcomes))
    hit = people_hit(side.episodes.values())
    if hit is not None:
        summary["people_hit"] = hit
    return summary


def _notes(before: Side, after: Side) -> list[str]:
    notes = []
    if any(_UNKNOWN in m for m in (*before.machines, *after.machines)):
        notes.append(
            "a report does not name its CPU or numpy's SIMD kernels (it predates them): the "
            "machines may differ, and outcomes depend on those kernels"
        )
    elif set(before.machines) != set(after.machines) or len(before.machines) > 1:
        notes.append(
            "the reports come from different machines, and outcomes depend on the CPU's SIMD "
            "kernels: the difference mixes the change with the machines"
        )
    changed = sorted(
        k
        for k in set(before.scenario_params) | set(after.scenario_params)
        if before.scenario_params.get(k) != after.scenario_params.get(k)
    )
    if changed:
        notes.append(f"scenario parameters differ: {', '.join(changed)}")
    return notes


def format_interval(ci: list[float] | None, signed: bool = False) -> str:
    """``[97.9, 99.6] %``; ``signed``: a change, ``[+0.4, +1.5] points``."""
    if ci is None:
        return "-"
    if signed:
        return f"[{100 * ci[0]:+.1f}, {100 * ci[1]:+.1f}] points"
    return f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}] %"


def _rate(rate: float, ci: list[float] | None) -> str:
    interval = f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]" if ci else ""
    return f"{100 * rate:.1f} %{interval}"


def format_comparison(result: dict[str, Any]) -> str:
    """The comparison as Markdown: rates with intervals, changes and p-values, changed episodes."""
    b, a = result["before"], result["after"]
    seeds = ", ".join(str(s) for s in result["report_seeds"]) or "?"
    lines = [
        f"Paired comparison on `{result['scenario']}`: {result['episodes']} episodes "
        f"(--seed {seeds}), before `{b['policy']}`, after `{a['policy']}`",
        "",
        "| outcome | before (95 % CI) | after (95 % CI) | gained | lost | p (exact McNemar) |",
        "|---|---|---|---|---|---|",
    ]
    for o in OUTCOMES:
        t = result["tests"][o]
        lines.append(
            f"| {o} | {_rate(b[f'{o}_rate'], b[f'{o}_ci95'])} "
            f"| {_rate(a[f'{o}_rate'], a[f'{o}_ci95'])} | {len(t['gained'])} | {len(t['lost'])} "
            f"| {t['p_value']:.3g} |"
        )
    s = result["tests"]["success"]
    if "change_block_ci95" in s:
        lines += [
            "",
            f"Recorded crowd: episodes that start close together replay the same people. "
            f"Resampling {BLOCK_S:g} s blocks of the recording instead of episodes (95 %): "
            f"success before {format_interval(b['success_block_ci95'])}, after "
            f"{format_interval(a['success_block_ci95'])}, its change "
            f"{format_interval(s['change_block_ci95'], signed=True)}; collision before "
            f"{format_interval(b['collision_block_ci95'])}, after "
            f"{format_interval(a['collision_block_ci95'])}, its change "
            f"{format_interval(result['tests']['collision']['change_block_ci95'], signed=True)}.",
        ]
    lines += [
        "",
        f"Became successes: {', '.join(s['gained']) or 'none'}.",
        f"Stopped succeeding: {', '.join(s['lost']) or 'none'}.",
        "(Episodes as `seed#index`. p: how likely a split of the changed episodes at least this "
        "uneven is if the change did nothing.)",
    ]
    hit = [
        f"{label} {format_people_hit(side['people_hit'])}"
        for label, side in (("before", b), ("after", a))
        if "people_hit" in side
    ]
    if hit:
        lines += [
            "",
            "People hit (the recording's person ids; collisions in brackets where more than "
            "one; episodes replaying one encounter fail together): " + "; ".join(hit) + ".",
        ]
    lines += [f"Note: {n}." for n in result["notes"]]
    return "\n".join(lines)
