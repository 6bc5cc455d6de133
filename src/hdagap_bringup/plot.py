"""Pictures of runs and benchmarks (matplotlib's object API: Agg rendering, no display, no pyplot).

* :func:`plot_run`: an episode from its MCAP alone, like the paper's figure 5: the agents drawn
  every ``snapshot_period_s`` and at the end, dark at the start and lighter over time, the
  robot's path, its start, the goal, and contacts marked.
* :func:`plot_benchmark`: success and collision rates per mode and scenario from ``bench`` JSON
  reports.

Contacts. The recording holds each step's ground truth (``/hdagap/ground_truth``) and odometry
(``/odom``) at the same stamp. A contact is a step where the robot is within an agent's radius of
its centre (the paper's collision distance is the agent radius). The simulator ends an episode
*within* the step where contact happens and does not publish that step, so the last recorded
step is also checked ahead: robot and agents moved on with their recorded velocities for one
step, closest approach below the radius. A ``result.json`` beside the recording (the run folder's
own) supplies the outcome for the title when present.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from geometry_msgs.msg import PoseStamped
from matplotlib.collections import EllipseCollection
from matplotlib.figure import Figure
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2

from hdagap_bringup.compare import rate_interval
from hdagap_bringup.mcap_io import Recording
from hdagap_msgs_py import codecs
from hdagap_msgs_py.topics import GOAL_POSE, GROUND_TRUTH, ODOM
from hdagap_msgs_py.types import FloatArray

PATH_COLOR = "#d62728"
"""The robot's path (tests read this colour back from the picture)."""
CONTACT_COLOR = "black"
GOAL_COLOR = "#2ca02c"
AGENT_CMAP = "Blues_r"
"""Dark (early) to light (late)."""
FIGURE_SIZE_IN = (6.0, 6.0)
DPI = 100


@dataclass
class RunTrace:
    """What a recording says about an episode.

    Attributes:
        robot_t_s: odometry stamps, s.
        robot_xy_m: robot positions ``(n, 2)`` in ``odom``.
        robot_v_mps: robot velocities ``(n, 2)`` in ``odom``.
        truth_t_s: ground-truth stamps, s.
        truth: the ground-truth tables at those stamps.
        goal_xy_m: the goal (``/goal_pose``), if recorded.
        outcome: from ``result.json`` beside the recording, if there is one.
    """

    robot_t_s: FloatArray
    robot_xy_m: FloatArray
    robot_v_mps: FloatArray
    truth_t_s: FloatArray
    truth: list[np.ndarray]
    goal_xy_m: tuple[float, float] | None
    outcome: str | None = None


def read_run(path: Path) -> RunTrace:
    """The robot's odometry, the ground truth and the goal of a recording.

    Raises:
        ValueError: the recording has no odometry.
    """
    recording = Recording(path)
    odom: dict[int, tuple[float, float, float, float]] = {}
    truth: dict[int, np.ndarray] = {}
    goal = None
    for m in recording.messages([ODOM, GROUND_TRUTH, GOAL_POSE]):
        if m.topic == ODOM:
            state = codecs.decode_odometry(deserialize_message(m.data, Odometry))
            # A step published again (lockstep) carries the same stamp: keep one.
            odom[round(state.stamp_s * 1e9)] = (state.x_m, state.y_m, state.vx_mps, state.vy_mps)
        elif m.topic == GROUND_TRUTH:
            msg = deserialize_message(m.data, PointCloud2)
            truth[codecs.table_stamp_ns(msg)] = codecs.decode_ground_truth(msg)
        elif goal is None:
            goal = codecs.decode_goal(deserialize_message(m.data, PoseStamped))
    if not odom:
        raise ValueError(f"{path} has no {ODOM} messages")
    stamps = sorted(odom)
    states = np.array([odom[s] for s in stamps])
    outcome = None
    result_file = path.parent / "result.json"
    if result_file.is_file():
        try:
            outcome = json.loads(result_file.read_text()).get("outcome")
        except ValueError:
            outcome = None
    truth_stamps = sorted(truth)
    return RunTrace(
        robot_t_s=np.array(stamps, dtype=float) * 1e-9,
        robot_xy_m=states[:, :2],
        robot_v_mps=states[:, 2:],
        truth_t_s=np.array(truth_stamps, dtype=float) * 1e-9,
        truth=[truth[s] for s in truth_stamps],
        goal_xy_m=goal,
        outcome=outcome,
    )


def contacts(trace: RunTrace, dt_s: float | None = None) -> FloatArray:
    """Robot positions ``(k, 2)`` where a contact with an agent begins (see the module's docstring).

    Args:
        trace: the run.
        dt_s: the step for the look-ahead from the last step; default: the recorded step.
    """
    index = {round(t * 1e9): i for i, t in enumerate(trace.robot_t_s)}
    found = []
    touching = False
    for t_s, agents in zip(trace.truth_t_s, trace.truth, strict=True):
        i = index.get(round(t_s * 1e9))
        if i is None or not len(agents):
            continue
        xy = np.column_stack([agents["x"], agents["y"]])
        was_touching = touching
        touching = bool(np.any(np.hypot(*(xy - trace.robot_xy_m[i]).T) < agents["radius"]))
        if touching and not was_touching:
            found.append(trace.robot_xy_m[i])
    if trace.truth and len(trace.truth_t_s) > 1:
        step_s = dt_s if dt_s is not None else float(np.median(np.diff(trace.truth_t_s)))
        agents = trace.truth[-1]
        i = index.get(round(trace.truth_t_s[-1] * 1e9))
        if i is not None and len(agents):
            rel = np.column_stack([agents["x"], agents["y"]]) - trace.robot_xy_m[i]
            rel_v = np.column_stack([agents["vx"], agents["vy"]]) - trace.robot_v_mps[i]
            # Closest approach of straight relative motion within [0, step].
            speed_sq = np.maximum(np.sum(rel_v**2, axis=1), 1e-300)
            tau = np.clip(-np.sum(rel * rel_v, axis=1) / speed_sq, 0.0, step_s)
            closest = np.hypot(*(rel + tau[:, None] * rel_v).T)
            hit = np.flatnonzero(closest < agents["radius"])
            if len(hit):
                k = hit[np.argmin(closest[hit])]
                found.append(trace.robot_xy_m[i] + tau[k] * trace.robot_v_mps[i])
    return np.array(found, dtype=float).reshape(-1, 2)


def plot_run(
    trace: RunTrace, output: Path, snapshot_period_s: float = 10.0, title: str | None = None
) -> Figure:
    """Draw the run (see the module's docstring) and save it as PNG; returns the figure."""
    fig = Figure(figsize=FIGURE_SIZE_IN, dpi=DPI)
    ax = fig.add_axes((0.13, 0.08, 0.68, 0.84))
    cax = fig.add_axes((0.85, 0.08, 0.03, 0.84))
    t_end = float(trace.robot_t_s[-1]) if len(trace.robot_t_s) else 1.0
    cmap = matplotlib.colormaps[AGENT_CMAP]
    # Darkest at the start; the light end of the map is cut so late agents stay visible.
    norm = matplotlib.colors.Normalize(vmin=0.0, vmax=max(t_end, 1e-9) / 0.8)
    next_t, centers, sizes, colors, snapshot_t = -math.inf, [], [], [], []
    last = len(trace.truth) - 1
    for k, (t_s, agents) in enumerate(zip(trace.truth_t_s, trace.truth, strict=True)):
        # The last step too: the crowd as the run ended (what the robot hit, if it did).
        if (t_s + 1e-9 < next_t and k != last) or not len(agents):
            continue
        next_t = t_s + snapshot_period_s
        snapshot_t.append(t_s)
        centers.append(np.column_stack([agents["x"], agents["y"]]))
        sizes.append(2 * agents["radius"])
        colors += [cmap(norm(t_s))] * len(agents)
    if centers:
        offsets, diameters = np.vstack(centers), np.concatenate(sizes)
        edges = np.array(colors)
        faces = edges.copy()
        faces[:, 3] = 0.35  # snapshots overlap: translucent discs, opaque outlines
        ax.add_collection(
            EllipseCollection(
                diameters,
                diameters,
                np.zeros_like(diameters),
                units="xy",
                offsets=offsets,
                offset_transform=ax.transData,
                facecolors=faces,
                edgecolors=edges,
                linewidths=1.0,
                zorder=1,
            )
        )
    ax.plot(*trace.robot_xy_m.T, color=PATH_COLOR, lw=2.0, zorder=3, label="robot")
    if snapshot_t:
        # Where the robot was at each snapshot, in the snapshot's colour.
        at = np.searchsorted(trace.robot_t_s, np.array(snapshot_t) - 1e-9).clip(
            0, len(trace.robot_t_s) - 1
        )
        x_m, y_m = trace.robot_xy_m[at].T
        ax.scatter(
            x_m,
            y_m,
            s=18,
            c=[cmap(norm(t)) for t in snapshot_t],
            edgecolors=PATH_COLOR,
            zorder=4,
        )
    ax.plot(*trace.robot_xy_m[0], "o", color=PATH_COLOR, ms=7, zorder=4, label="start")
    if trace.goal_xy_m is not None:
        ax.plot(*trace.goal_xy_m, "*", color=GOAL_COLOR, ms=16, zorder=4, label="goal")
    hits = contacts(trace)
    if len(hits):
        ax.plot(*hits.T, "x", color=CONTACT_COLOR, ms=12, mew=3, zorder=5, label="collision")
    points = [trace.robot_xy_m, *centers]
    if trace.goal_xy_m is not None:
        points.append(np.array([trace.goal_xy_m]))
    everything = np.vstack(points)
    lo, hi = everything.min(axis=0) - 0.05, everything.max(axis=0) + 0.05
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m, odom)")
    ax.set_ylabel("y (m, odom)")
    outcome = trace.outcome or ("collision" if len(hits) else "no contact")
    ax.set_title(title or f"{outcome}, {t_end:.1f} s")
    ax.legend(loc="best", fontsize=8, framealpha=0.8)
    fig.colorbar(
        matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), cax=cax, label="agents at time (s)"
    )
    cax.set_ylim(0.0, t_end)
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=DPI)
    return fig


def _modes_of(document: dict[str, Any]) -> dict[str, dict[str, Any]]:
    if "modes" in document:
        return dict(document["modes"])
    return {document["mode"]: document}


def _rate_interval(report: dict[str, Any], outcome: str, rate: float) -> list[float] | None:
    """The interval to draw for one rate: the block interval if the report has one, else
    Wilson's from its episode count (``None`` without either)."""
    block = report.get(f"{outcome}_block_ci95")
    if block is not None:
        return list(block)
    n = report.get("episodes")
    return rate_interval(round(rate * n), n) if n else None


def plot_benchmark(documents: Sequence[dict[str, Any]], output: Path) -> Figure:
    """Success and collision rates, one group of bars per scenario and mode, with their 95 %
    intervals, saved as PNG: a recorded crowd's block intervals (``*_block_ci95``, which count
    that its episodes replay overlapping stretches of one recording), otherwise the Wilson
    interval where a report gives its episode count.

    Args:
        documents: ``bench`` JSON reports (one scenario each, one or several modes).
        output: the PNG to write.

    Raises:
        ValueError: no documents, or one that is not a ``bench`` report.
    """
    groups: list[tuple[str, float, float]] = []
    intervals: list[tuple[list[float] | None, list[float] | None]] = []
    for document in documents:
        try:
            for mode, report in _modes_of(document).items():
                label = f"{document['scenario']}\n{mode}"
                success, collision = report["success_rate"], report["collision_rate"]
                groups.append((label, success, collision))
                intervals.append(
                    (
                        _rate_interval(report, "success", success),
                        _rate_interval(report, "collision", collision),
                    )
                )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a bench report (missing {exc})") from None
    if not groups:
        raise ValueError("no bench reports to plot")
    fig = Figure(figsize=(max(4.0, 1.2 * len(groups) + 1.5), 4.0), dpi=DPI)
    ax = fig.add_subplot()
    x = np.arange(len(groups))
    success = np.array([g[1] for g in groups]) * 100
    collision = np.array([g[2] for g in groups]) * 100
    ax.bar(x - 0.2, success, 0.4, color=GOAL_COLOR, label="success")
    ax.bar(x + 0.2, collision, 0.4, color=PATH_COLOR, label="collision")
    for xi, (_, success_rate, collision_rate), (success_ci, collision_ci) in zip(
        x, groups, intervals, strict=True
    ):
        for offset, rate, ci in (
            (-0.2, success_rate, success_ci),
            (0.2, collision_rate, collision_ci),
        ):
            if ci is not None:
                low, high = ci
                ax.errorbar(
                    xi + offset,
                    100 * rate,
                    # A percentile bootstrap need not contain the rate itself.
                    yerr=[[max(100 * (rate - low), 0.0)], [max(100 * (high - rate), 0.0)]],
                    color="black",
                    capsize=3,
                    linewidth=0.8,
                )
    for xi, s, c in zip(x, success, collision, strict=True):
        ax.text(xi - 0.2, s + 1, f"{s:.0f}", ha="center", fontsize=8)
        ax.text(xi + 0.2, c + 1, f"{c:.0f}", ha="center", fontsize=8)
    ax.set_xticks(x, [g[0] for g in groups], fontsize=8)
    ax.set_ylim(0, 125)  # room for the legend above the 100 % bars
    ax.set_ylabel("% of episodes")
    ax.legend(fontsize=8, loc="upper center", ncols=2)
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=DPI)
    return fig
