"""The README's bad-input table is what the stack does: this module makes it and checks it.

Each row feeds one bad input to the cores the nodes run (tracking, safety, planning) after a
clean start, and describes what came out: the causes counted and the effect. Run
``python test/bringup/test_reliability_table.py`` to print the table for the README.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from hdagap_bringup.stack import PlanningCore, SafetyCore, StackParams, TrackingCore
from hdagap_msgs_py.types import LaserScanData, Plan, RobotState, SafeDistances, empty_tracks
from hdagap_sim.lidar import cast_scan
from hdagap_sim.scenarios import get_scenario
from hdagap_tracking import kalman

README = Path(__file__).resolve().parents[2] / "README.md"
START, END = "<!-- bad-input-table:start -->", "<!-- bad-input-table:end -->"
SCENARIO = get_scenario("paper-20")
PARAMS = StackParams.for_scenario(SCENARIO)
AGENT = np.array([[0.1, 0.05]])
DT = SCENARIO.dt_s

Row = tuple[str, str, str]


def _scan(t: float, *, n_beams: int = 360, fov_rad: float = 2 * math.pi) -> LaserScanData:
    return cast_scan(
        (0.0, 0.0),
        0.0,
        AGENT,
        0.05,
        n_beams=n_beams,
        range_max_m=0.2,
        fov_rad=fov_rad,
        noise_sigma_m=0.0,
        rng=np.random.default_rng(0),
        stamp_s=t,
    )


def _pose(t: float) -> RobotState:
    return RobotState(0.0, 0.0, 0.0, 0.0, 0.0, t)


def _tracking() -> tuple[TrackingCore, float]:
    """A tracking core with the agent's track confirmed; the time of the next scan."""
    core = TrackingCore(PARAMS.detector, PARAMS.tracker)
    for k in range(4):
        core.step(_scan(0.1 * k), _pose(0.1 * k))
    return core, 0.4


def _with_ranges(scan: LaserScanData, edit: Callable[[np.ndarray], None]) -> LaserScanData:
    ranges = scan.ranges_m.copy()
    edit(ranges)
    return replace(scan, ranges_m=ranges)


def _tracking_row(label: str, bad: Callable[[float], LaserScanData]) -> Row:
    core, t = _tracking()
    before = core.tracker.tracks()
    # What the track's position deviation would be if the scan updated nothing.
    _, p_pred = kalman.predict(
        np.zeros((1, 4)), before["cov"][:1], DT, PARAMS.tracker.process_noise_q_m2ps3
    )
    sigma_pred = math.sqrt(p_pred[0, 0, 0])
    tracks = core.step(bad(t), _pose(t))
    counted = ", ".join(f"`{k}`" for k in core.counters.values) or "none"
    if len(tracks) == 0:
        effect = "no confirmed track right after"
    else:
        err_mm = 1000 * math.hypot(tracks["x"][0] - AGENT[0, 0], tracks["y"][0] - AGENT[0, 1])
        sigma = math.sqrt(tracks["cov"][0, 0, 0])
        how = "updated" if sigma < sigma_pred * (1 - 1e-9) else "coasts (predicted only)"
        effect = f"{len(tracks)} track, {how}, {err_mm:.1f} mm from the agent"
    if "time_backwards" in core.last_causes:
        effect = f"tracks reset ({effect}; `tracker.time_reset` = 1)"
    return label, counted, effect


def tracking_rows() -> list[Row]:
    def holes(ranges: np.ndarray, value: float) -> None:
        ranges[np.flatnonzero(np.isfinite(ranges))[::3]] = value

    return [
        _tracking_row(
            "NaN on every third return",
            lambda t: _with_ranges(_scan(t), lambda r: holes(r, np.nan)),
        ),
        _tracking_row(
            "-inf on every third return",
            lambda t: _with_ranges(_scan(t), lambda r: holes(r, -np.inf)),
        ),
        _tracking_row(
            "negative range on every third return",
            lambda t: _with_ranges(_scan(t), lambda r: holes(r, -0.05)),
        ),
        _tracking_row(
            "`range_min` 0.09 m, above every return of the agent",
            lambda t: replace(_scan(t), range_min_m=0.09),
        ),
        _tracking_row(
            "finite 5 m on the 100 empty beams behind the robot (beyond `range_max`)",
            lambda t: _with_ranges(_scan(t), lambda r: r.__setitem__(slice(0, 100), 5.0)),
        ),
        _tracking_row("zero beams", lambda t: replace(_scan(t), ranges_m=np.zeros(0))),
        _tracking_row(
            "`angle_increment` NaN", lambda t: replace(_scan(t), angle_increment_rad=math.nan)
        ),
        _tracking_row("`range_max` <= `range_min`", lambda t: replace(_scan(t), range_max_m=0.0)),
        _tracking_row("beam count 360 -> 720", lambda t: _scan(t, n_beams=720)),
        _tracking_row(
            "180° field of view (181 beams)",
            lambda t: _scan(t, n_beams=181, fov_rad=math.pi),
        ),
        _tracking_row(
            "370 beams of 1° (more than a turn)",
            lambda t: replace(
                _scan(t),
                ranges_m=np.concatenate([_scan(t).ranges_m, _scan(t).ranges_m[:10]]),
            ),
        ),
        _tracking_row("stamp 5 s before the last (bag loop)", lambda t: _scan(t - 5.0)),
        _tracking_row("`frame_id: laser`", lambda t: replace(_scan(t), frame_id="laser")),
    ]


def _odom_nan_row() -> Row:
    core, t = _tracking()
    tracks = core.step(_scan(t), RobotState(math.nan, 0.0, 0.0, 0.0, 0.0, t))
    return (
        "odometry x = NaN at a scan",
        ", ".join(f"`{k}`" for k in core.counters.values),
        f"scan not used, {len(tracks)} track coasts",
    )


def _safety() -> SafetyCore:
    return SafetyCore(
        SCENARIO.make_robot_model(), PARAMS.reference, PARAMS.ssa, DT, staleness=PARAMS.staleness
    )


def _moving(t: float, speed: float = 0.02) -> RobotState:
    return RobotState(0.0, 0.0, 0.0, speed, 0.0, t)


def _straight_plan(t: float) -> Plan:
    return Plan(t, DT, np.arange(31)[:, None] * np.array([0.002, 0.0]))


def _speeds(cmds: list) -> str:  # type: ignore[type-arg]
    return " → ".join(f"{c.linear_x_mps:.3f}" for c in cmds)


def safety_rows() -> list[Row]:
    timeouts = PARAMS.staleness
    rows = []

    core = _safety()
    core.offer(_straight_plan(0.0))
    core.step(0.1, _moving(0.1), empty_tracks())
    cmds = [core.step(t, _moving(t, v), empty_tracks()) for t, v in ((1.2, 0.02), (1.3, 0.01))]
    core.offer(_straight_plan(1.4))
    cmds.append(core.step(1.4, _moving(1.4, 0.0), empty_tracks()))
    rows.append(
        (
            f"no new plan for {timeouts.plan_timeout_s + 0.1:.1f} s",
            ", ".join(f"`{k}`" for k in core.counters.values),
            f"plan dropped, brakes (SSA-filtered): {_speeds(cmds[:2])} m/s; "
            f"a new plan resumes: {cmds[2].linear_x_mps:.3f} m/s",
        )
    )

    core = _safety()
    core.offer(_straight_plan(0.0))
    core.step(0.1, _moving(0.1), empty_tracks())
    cmds = [core.step(t, _moving(0.1), empty_tracks()) for t in (0.7, 0.8, 0.9)]
    rows.append(
        (
            f"odometry {0.6:.1f} s older than the tracks (limit {timeouts.odom_timeout_s} s)",
            ", ".join(f"`{k}`" for k in core.counters.values),
            f"blind braking ramp {_speeds(cmds)} m/s, yaw rate "
            f"{max(abs(c.angular_z_radps) for c in cmds):.0f}",
        )
    )

    core = _safety()
    core.offer(_straight_plan(0.0))
    core.step(0.1, _moving(0.1), empty_tracks())
    idle = [core.idle(t) for t in (0.55, 0.65, 0.7, 0.75, 0.85)]
    sent = [c for c in idle if c is not None]
    rows.append(
        (
            f"no tracks from 0.1 s on, node clock at 0.55 ... 0.85 s "
            f"(limit {timeouts.scan_timeout_s} s)",
            ", ".join(f"`{k}`" for k in core.counters.values),
            f"node brakes on its own, one command per control period: {_speeds(sent)} m/s",
        )
    )

    core = _safety()
    core.offer(_straight_plan(0.0))
    core.step(0.1, _moving(0.1), empty_tracks())
    late = core.step(0.2, _moving(0.2), empty_tracks(), now_s=1.0)
    rows.append(
        (
            "tracks stamped 0.8 s before the node's clock",
            ", ".join(f"`{k}`" for k in core.counters.values),
            f"blind braking: {late.linear_x_mps:.3f} m/s",
        )
    )

    core = _safety()
    tracks = empty_tracks(3)
    tracks["x"], tracks["y"] = [0.05, math.nan, 0.1], [0.0, 0.0, 0.1]
    tracks["vx"] = [0.0, 0.0, math.inf]
    core.offer(_straight_plan(0.0))
    cmd = core.step(0.1, _moving(0.1), tracks)
    ignored = core.controller.counters.values.get("ignored_tracks", 0)
    modified = core.controller.counters.values["modified"]
    rows.append(
        (
            "a track with NaN position, one with inf velocity, beside one 5 cm ahead",
            f"`safety_ignored_tracks` = {ignored}",
            f"finite command ({cmd.linear_x_mps:.3f} m/s, {cmd.angular_z_radps:.2f} rad/s); "
            f"the finite track constrains the SSA (modified: {modified})",
        )
    )

    core = _safety()
    core.offer(_straight_plan(0.0))
    core.step(0.1, _moving(0.1), empty_tracks())
    holed = _straight_plan(0.2).positions_m.copy()
    holed[5] = math.nan
    core.offer(Plan(0.2, DT, holed))
    cmd = core.step(0.2, _moving(0.2), empty_tracks())
    rows.append(
        (
            "a plan with a NaN waypoint",
            ", ".join(f"`{k}`" for k in core.counters.values),
            f"not adopted; the previous plan is followed ({cmd.linear_x_mps:.3f} m/s)",
        )
    )

    core = _safety()
    core.offer(_straight_plan(10.0))
    core.step(10.0, _moving(10.0), empty_tracks())
    core.step(0.0, _moving(0.0, 0.0), empty_tracks())
    rows.append(
        (
            "tracks stamped 10 s before the last (safety node)",
            ", ".join(f"`{k}`" for k in core.counters.values),
            f"plans dropped (active plan: {core.active_plan})",
        )
    )
    return rows


def planner_rows() -> list[Row]:
    tracks = empty_tracks(2)
    tracks["x"], tracks["y"] = [0.0, 0.05], [0.06, 0.07]
    n = PARAMS.planner.horizon_steps
    safe = SafeDistances(0.0, DT, tracks["id"], np.full((2, n + 6), 0.03), n)
    failing = replace(PARAMS.planner, cfs=replace(PARAMS.planner.cfs, max_iter=1))
    core = PlanningCore(failing, replace(PARAMS.schedule, latency_steps=0), (0.0, 1.0))
    result = core.step(0.0, _pose(0.0), tracks, safe)
    assert result is not None
    same = bool(np.array_equal(result.chosen, result.reference))
    return [
        (
            "OSQP stops short in CFS (`planner.cfs.max_iter: 1`)",
            f"`cfs_failed` = {core.counters.values.get('cfs_failed', 0)}",
            f"plan is the DAGap reference trajectory: {same}",
        )
    ]


def table() -> str:
    lines = ["| bad input | counted as | what the stack did |", "|---|---|---|"]
    for row in [*tracking_rows(), _odom_nan_row(), *safety_rows(), *planner_rows()]:
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def test_readme_table_is_what_the_stack_does() -> None:
    text = README.read_text()
    assert START in text and END in text, "README lacks the bad-input table markers"
    shown = text.split(START, 1)[1].split(END, 1)[0].strip()
    assert shown == table(), "regenerate: python test/bringup/test_reliability_table.py"


if __name__ == "__main__":
    print(table())
