"""Pictures: a run from its MCAP alone (path, agents, goal, contacts) and bench summaries."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.colors
import matplotlib.image
import numpy as np
import pytest
from rclpy.serialization import serialize_message

from hdagap_bringup.cli import main
from hdagap_bringup.mcap_io import RecordingWriter
from hdagap_bringup.plot import (
    DPI,
    FIGURE_SIZE_IN,
    PATH_COLOR,
    RunTrace,
    contacts,
    plot_benchmark,
    plot_run,
    read_run,
)
from hdagap_msgs_py import codecs
from hdagap_msgs_py.topics import GOAL_POSE, GROUND_TRUTH, ODOM
from hdagap_msgs_py.types import GROUND_TRUTH_DTYPE, RobotState

STEP_S = 0.1
SPEED_MPS = 0.02


def agents_at(xy: list[tuple[float, float]], velocity=(0.0, 0.0)) -> np.ndarray:
    table = np.zeros(len(xy), GROUND_TRUTH_DTYPE)
    table["id"] = np.arange(len(xy))
    table["x"], table["y"] = np.array(xy, dtype=float).T
    table["vx"], table["vy"] = velocity
    table["radius"] = 0.05
    return table


def write_run(path: Path, agents: np.ndarray, steps: int, repeat_every: int = 0) -> None:
    """The robot drives straight up from (0, -0.5) at 2 cm/s; the agents stand still."""
    with RecordingWriter(path) as writer:
        writer.add_topic(ODOM, "nav_msgs/msg/Odometry")
        writer.add_topic(GROUND_TRUTH, "sensor_msgs/msg/PointCloud2")
        writer.add_topic(GOAL_POSE, "geometry_msgs/msg/PoseStamped")
        writer.write(GOAL_POSE, serialize_message(codecs.encode_goal((0.0, 0.6), 0)), 0, 0)
        for i in range(steps):
            t_ns = i * 100_000_000
            state = RobotState(0.0, -0.5 + SPEED_MPS * STEP_S * i, 1.5708, 0.0, SPEED_MPS, i / 10)
            odom = serialize_message(codecs.encode_odometry(state))
            truth = serialize_message(codecs.encode_ground_truth(agents, t_ns))
            for _ in range(2 if repeat_every and i % repeat_every == 0 else 1):
                writer.write(ODOM, odom, t_ns, t_ns)
                writer.write(GROUND_TRUTH, truth, t_ns, t_ns)


def test_run_picture_draws_the_path_in_its_colour(tmp_path: Path) -> None:
    mcap = tmp_path / "run.mcap"
    write_run(mcap, agents_at([(0.3, 0.0), (-0.3, 0.2)]), steps=400, repeat_every=7)
    trace = read_run(mcap)
    assert len(trace.robot_t_s) == 400  # repeated steps (lockstep) read once
    assert trace.goal_xy_m == (0.0, 0.6) and len(contacts(trace)) == 0
    png = tmp_path / "run.png"
    fig = plot_run(trace, png)
    image = matplotlib.image.imread(png)
    assert image.shape[:2] == (FIGURE_SIZE_IN[1] * DPI, FIGURE_SIZE_IN[0] * DPI)
    # Sample the path between the snapshot dots (every 10 s = 100 steps) and the start.
    ax = fig.axes[0]
    path = trace.robot_xy_m[[i for i in range(20, 400, 7) if 8 < i % 100 < 92]]
    px = ax.transData.transform(path)
    rows = np.round(image.shape[0] - px[:, 1]).astype(int)
    cols = np.round(px[:, 0]).astype(int)
    colours = image[rows, cols, :3]
    want = np.array(matplotlib.colors.to_rgb(PATH_COLOR))
    assert np.mean(np.abs(colours - want).max(axis=1) < 0.05) > 0.95
    # Off the path, right of it, the background (white) or an agent, never the path colour.
    off = image[rows, cols + 40, :3]
    assert not np.any(np.abs(off - want).max(axis=1) < 0.05)


def test_contacts_are_found_in_the_steps_and_ahead_of_the_last(tmp_path: Path) -> None:
    mcap = tmp_path / "hit.mcap"
    write_run(mcap, agents_at([(0.0, -0.401)]), steps=80)  # right on the path
    trace = read_run(mcap)
    hits = contacts(trace)
    # Within 5 cm of the agent from step 25 (y = -0.45) to 74: one contact, where it begins.
    assert hits == pytest.approx(np.array([[0.0, -0.45]]))
    plot_run(trace, tmp_path / "hit.png")

    # The simulator stops within the step of contact and does not publish it: the last
    # recorded step is 5.1 cm away, closing at 2 cm/s, so contact comes 0.05 s into the next.
    agent = agents_at([(0.0, 0.051)])
    last = RunTrace(
        robot_t_s=np.array([0.0, 0.1]),
        robot_xy_m=np.array([[0.0, -0.002], [0.0, 0.0]]),
        robot_v_mps=np.array([[0.0, 0.02], [0.0, 0.02]]),
        truth_t_s=np.array([0.0, 0.1]),
        truth=[agent, agent],
        goal_xy_m=None,
    )
    (hit,) = contacts(last)
    assert hit == pytest.approx([0.0, 0.002])
    moving_away = RunTrace(**{**last.__dict__, "robot_v_mps": -last.robot_v_mps})
    assert len(contacts(moving_away)) == 0


def bench_document(scenario: str, rates: dict[str, tuple[float, float]]) -> dict:
    return {
        "scenario": scenario,
        "modes": {m: {"success_rate": s, "collision_rate": c} for m, (s, c) in rates.items()},
    }


def test_bench_summary_has_a_bar_per_rate(tmp_path: Path) -> None:
    docs = [
        bench_document("paper-20", {"sgap": (0.4, 0.6), "full": (0.98, 0.02)}),
        {"scenario": "paper-50", "mode": "full", "success_rate": 0.97, "collision_rate": 0.02},
    ]
    fig = plot_benchmark(docs, tmp_path / "bench.png")
    heights = [round(p.get_height(), 6) for p in fig.axes[0].patches]
    assert heights == [40.0, 98.0, 97.0, 60.0, 2.0, 2.0]  # successes, then collisions
    labels = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert labels == ["paper-20\nsgap", "paper-20\nfull", "paper-50\nfull"]
    with pytest.raises(ValueError, match="not a bench report"):
        plot_benchmark([{"scenario": "x"}], tmp_path / "bad.png")


def test_bench_summary_draws_the_wilson_interval_of_each_rate(tmp_path: Path) -> None:
    doc = {"scenario": "eth", "mode": "full", "success_rate": 0.95, "collision_rate": 0.05}
    fig = plot_benchmark([{**doc, "episodes": 100}], tmp_path / "ci.png")
    bars = [c.get_segments()[0] for c in fig.axes[0].collections]  # one error bar per rate
    spans = sorted(float(end[1]) for seg in bars for end in seg)
    # 5 and 95 of 100 episodes, in %: the Wilson interval, not the rate +- a normal error.
    assert spans == pytest.approx([2.15, 11.18, 88.82, 97.85], abs=0.01)
    assert not plot_benchmark([doc], tmp_path / "no_n.png").axes[0].collections
    # A recorded crowd's block intervals, where the report has them, are drawn instead.
    blocks = {"success_block_ci95": [0.9, 0.99], "collision_block_ci95": [0.01, 0.1]}
    fig = plot_benchmark([{**doc, "episodes": 100, **blocks}], tmp_path / "blocks.png")
    bars = [c.get_segments()[0] for c in fig.axes[0].collections]
    assert sorted(float(end[1]) for seg in bars for end in seg) == pytest.approx([1, 10, 90, 99])


def test_plot_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mcap = tmp_path / "run.mcap"
    write_run(mcap, agents_at([(0.3, 0.0)]), steps=30)
    assert main(["plot", str(mcap), "-o", str(tmp_path / "run.png")]) == 0
    assert (tmp_path / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = tmp_path / "b.json"
    report.write_text(json.dumps(bench_document("paper-20", {"full": (1.0, 0.0)})))
    assert main(["plot", str(report), "-o", str(tmp_path / "b.png")]) == 0
    (tmp_path / "junk.mcap").write_bytes(b"not mcap")
    assert main(["plot", str(tmp_path / "junk.mcap"), "-o", str(tmp_path / "x.png")]) == 2
    assert main(["plot", str(mcap), str(report), "-o", str(tmp_path / "x.png")]) == 2
    assert "error:" in capsys.readouterr().err
