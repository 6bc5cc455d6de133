"""The live status: its text, in-place updates on a terminal, sparse lines in a log."""

from __future__ import annotations

import io

import pytest

from hdagap_bringup.node_runtime import RECENT_SAMPLES, live_statistics
from hdagap_bringup.orchestrator import StatusLine, status_text, track_clearance_m
from hdagap_msgs_py.types import RobotState, empty_tracks


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_log_gets_a_line_per_period_only() -> None:
    clock, log = FakeClock(), io.StringIO()
    status = StatusLine(log, log_period_s=10.0, clock=clock)
    for t in (0.0, 1.0, 5.0, 9.9, 10.5, 12.0, 20.0, 20.6):
        clock.now = t
        status.update(f"t {t}")
    status.update("final", force=True)
    status.close()
    assert log.getvalue().splitlines() == ["t 0.0", "t 10.5", "t 20.6", "final"]
    assert "\r" not in log.getvalue()


def test_a_terminal_line_is_rewritten_in_place() -> None:
    clock, tty = FakeClock(), Terminal()
    status = StatusLine(tty, clock=clock)
    status.update("a longer first text")
    clock.now = 0.1
    status.update("too soon")  # within 0.2 s: skipped
    clock.now = 0.3
    status.update("short")
    status.close()
    assert tty.getvalue() == "\ra longer first text" + "\rshort" + " " * 14 + "\n"


def test_a_terminal_line_is_cut_to_the_terminal_width() -> None:
    tty = Terminal()
    status = StatusLine(tty, columns=lambda: 10)
    status.update("0123456789abcdef")
    assert tty.getvalue() == "\r012345678"  # one column free: no wrap at the margin


def test_disabled_status_writes_nothing() -> None:
    log = io.StringIO()
    status = StatusLine(log, enabled=False)
    status.update("x", force=True)
    status.close()
    assert log.getvalue() == ""


def test_status_text_shows_time_goal_clearance_planning_and_ssa() -> None:
    odom = RobotState(0.3, 0.5, 0.0, 0.0, 0.02, stamp_s=42.0)
    stats = {
        "planner": {"timings_ms": {"plan_total": {"n": 80, "recent_median": 2.34}}},
        "safety": {"timings_ms": {"ssa": {"n": 200}}, "counters": {"ssa_modified": 50}},
    }
    text = status_text("run", odom, (0.3, 0.9), (0.0312, "true"), stats)
    assert text == (
        "run | t    42.0 s | to goal 0.400 m | clearance +0.031 m (true) | plan   2.3 ms "
        "| SSA modified 25.0 % of 200 steps"
    )
    # Solver and input trouble appears once it has happened.
    stats["safety"]["counters"].update(ssa_infeasible=7, safety_escape=9)
    stats["planner"]["counters"] = {"cfs_failed": 2}
    assert status_text("run", odom, None, None, stats).endswith(
        "| SSA modified 25.0 % of 200 steps | SSA infeasible 7, escape 9, CFS failed 2"
    )
    # Before the nodes report, only what is known.
    assert status_text("run", odom, None, None, {}) == "run | t    42.0 s"
    assert status_text("run", None, (0.3, 0.9), None, stats) == "run | waiting for /odom"


def test_clearance_from_tracks_is_the_nearest_track_minus_its_radius() -> None:
    tracks = empty_tracks(3)
    tracks["x"], tracks["y"] = [0.3, 0.0, -1.0], [0.4, 0.1, 0.0]
    tracks["radius"] = [0.05, 0.09, 0.05]
    assert track_clearance_m((0.0, 0.0), tracks) == pytest.approx(0.01)
    assert track_clearance_m((0.0, 0.0), empty_tracks(0)) is None


def test_live_statistics_summarise_the_newest_samples() -> None:
    samples = [1.0] * 100 + [0.002] * RECENT_SAMPLES  # old slow samples no longer count
    summary = live_statistics(
        "planner", {"timings_s": {"plan_total": samples, "cfs": []}, "counters": {"plans": 9}}
    )
    assert summary == {
        "node": "planner",
        "timings_ms": {
            "plan_total": {"n": 100 + RECENT_SAMPLES, "recent_median": pytest.approx(2.0)},
            "cfs": {"n": 0, "recent_median": None},
        },
        "counters": {"plans": 9},
    }
    assert live_statistics("sim", {}) == {"node": "sim", "timings_ms": {}, "counters": {}}
