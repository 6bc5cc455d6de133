"""Bad configuration never starts a node: exit code 2 and a message naming the parameter (and the
parameter file that set it), for every command that reads parameters (issue 4).

The command line runs in this process with the process-starting entry points replaced by ones
that fail the test, so "no node started" is checked directly; one case runs the real
``python -m hdagap_bringup`` to check the exit code and that no run folder appears.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hdagap_bringup import cli, orchestrator
from hdagap_bringup.mcap_io import RecordingWriter

BAD_FILES = {
    "syntax error": ("planner:\n  ros__parameters:\n    planner: {horizon_steps: 3\n", "line 3"),
    "not a mapping": ("- planner\n- safety\n", "does not map node names"),
    "empty file": ("", "does not map node names"),
    "no ros__parameters": ("planner:\n  planner: {horizon_steps: 3}\n", "ros__parameters"),
    "ros__parameters not a mapping": ("planner:\n  ros__parameters: 5\n", "ros__parameters"),
    "unknown node": ("navigator:\n  ros__parameters: {speed: 1}\n", "'navigator'"),
    "unknown parameter": (
        "planner:\n  ros__parameters:\n    planner: {horizon_stepz: 3}\n",
        "planner.horizon_stepz",
    ),
    "wrong type": (
        "planner:\n  ros__parameters:\n    planner: {horizon_steps: three}\n",
        "planner.horizon_steps",
    ),
    "wrong builtin type": ("tracking:\n  ros__parameters: {use_sim_time: 1}\n", "use_sim_time"),
    "negative radius": (
        "tracking:\n  ros__parameters:\n    detector: {agent_radius_m: -0.05}\n",
        "detector.agent_radius_m",
    ),
    "unknown scheduling policy": (
        "planner:\n  ros__parameters: {scheduling: realtime}\n",
        "scheduling",
    ),
    "unknown straight-line rule": (
        "planner:\n  ros__parameters:\n    planner: {straight_line: sometimes}\n",
        "planner.straight_line",
    ),
    "zero rate": ("safety:\n  ros__parameters: {control_period_s: 0.0}\n", "control_period_s"),
    "NaN": ("safety:\n  ros__parameters:\n    ssa: {d_min_m: .nan}\n", "ssa.d_min_m"),
    "NaN in a list": (
        "sim:\n  ros__parameters:\n    scenario: {field_x_m: [.nan, 1.0]}\n",
        "scenario.field_x_m",
    ),
    "out of range in a nested group": (
        "planner:\n  ros__parameters:\n    planner:\n      cfs: {reach_fraction: 1.5}\n",
        "planner.cfs.reach_fraction",
    ),
    "nodes disagree": (
        "uncertainty:\n  ros__parameters:\n    uncertainty: {dt_s: 0.2}\n",
        "uncertainty.dt_s",
    ),
}

COMMANDS = {
    "run": ["run", "--no-record"],
    "robot": ["robot", "--no-record"],
    "replay --live-stack": ["replay", "{recording}", "--live-stack", "--no-record"],
    "bench": ["bench", "--episodes", "1", "--no-progress"],
    "bench --graph": ["bench", "--graph", "--episodes", "1", "--no-progress"],
}

BAD_FLAGS = {
    "unknown scenario": (["run", "--scenario", "paper-7"], "--scenario"),
    "zero rate": (["run", "--rate", "0"], "--rate"),
    "negative rate": (["run", "--rate", "-2"], "--rate"),
    "infinite rate": (["run", "--rate", "inf"], "--rate"),
    "NaN rate": (["run", "--rate", "nan"], "--rate"),
    "negative noise": (["run", "--noise", "-0.01"], "--noise"),
    "zero field of view": (["bench", "--fov", "0"], "--fov"),
    "field of view over a turn": (["run", "--fov", "400"], "--fov"),
    "negative agents": (["bench", "--agents", "-3"], "--agents"),
    "too few beams": (["episode", "--beams", "2"], "--beams"),
    "speed range": (["bench", "--speed-max", "0.001"], "--speed-max"),
    "negative seed": (["run", "--seed", "-1"], "--seed"),
    "domain id": (["run", "--domain-id", "300"], "--domain-id"),
    "unknown node": (["run", "--nodes", "sim,navigator"], "--nodes"),
    "zero episodes": (["bench", "--episodes", "0"], "--episodes"),
    "zero workers": (["bench", "--workers", "0"], "--workers"),
    "graph bench zero rate": (["bench", "--graph", "--rate", "0"], "--rate"),
    "replay zero rate": (["replay", "{recording}", "--rate", "0"], "--rate"),
    "replay missing file": (["replay", "{missing}"], "recording"),
    "replay not an MCAP": (["replay", "{not_mcap}"], "not an MCAP file"),
    "NaN goal": (["robot", "--goal", "nan", "0"], "--goal"),
    "robot: unknown scenario": (["robot", "--scenario", "paper-7"], "--scenario"),
    "empty scan topic": (["robot", "--scan-topic", ""], "--scan-topic"),
    "invalid odom topic": (["robot", "--odom-topic", "odom topic"], "--odom-topic"),
    "cmd_vel onto the scan": (["robot", "--cmd-vel-topic", "/scan"], "--cmd-vel-topic"),
    "two robot topics the same": (
        ["robot", "--scan-topic", "/sensors", "--odom-topic", "/sensors"],
        "--odom-topic",
    ),
}


@pytest.fixture
def no_nodes(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if anything would start a node or an episode."""

    def started(*args: object, **kwargs: object) -> None:
        pytest.fail("a node or an episode was started despite the bad configuration")

    monkeypatch.setattr(orchestrator, "run", started)
    monkeypatch.setattr(orchestrator.Supervisor, "start", started)
    monkeypatch.setattr(cli, "run_benchmark", started)


@pytest.fixture
def paths(tmp_path: Path) -> dict[str, str]:
    recording = tmp_path / "in.mcap"
    with RecordingWriter(recording) as writer:
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    not_mcap = tmp_path / "notes.txt"
    not_mcap.write_text("not a recording\n")
    return {
        "recording": str(recording),
        "missing": str(tmp_path / "missing.mcap"),
        "not_mcap": str(not_mcap),
    }


def _main(argv: list[str], runs_dir: Path) -> int:
    return cli.main(
        [*argv, "--runs-dir", str(runs_dir)] if argv[0] in ("run", "robot", "replay") else argv
    )


@pytest.mark.usefixtures("no_nodes")
@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("case", BAD_FILES)
def test_bad_parameter_file_exits_2_naming_parameter_and_file(
    tmp_path: Path,
    paths: dict[str, str],
    capsys: pytest.CaptureFixture[str],
    command: str,
    case: str,
) -> None:
    text, named = BAD_FILES[case]
    params = tmp_path / f"{case.replace(' ', '_')}.yaml"
    params.write_text(text)
    argv = [a.format(**paths) for a in COMMANDS[command]] + ["--params", str(params)]
    runs = tmp_path / "runs"
    assert _main(argv, runs) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and named in err and params.name in err, err
    assert not runs.exists()


@pytest.mark.usefixtures("no_nodes")
@pytest.mark.parametrize("case", BAD_FLAGS)
def test_bad_flag_exits_2_naming_it(
    tmp_path: Path, paths: dict[str, str], capsys: pytest.CaptureFixture[str], case: str
) -> None:
    argv, named = BAD_FLAGS[case]
    runs = tmp_path / "runs"
    assert _main([a.format(**paths) for a in argv], runs) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and named in err, err
    assert not runs.exists()


def test_a_section_for_a_node_not_started_is_checked_too(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], no_nodes: None
) -> None:
    """The robot runs no simulator, yet a bad ``sim`` section of its file is an error, not
    silently dropped; a good one is accepted (the same file may serve ``run``)."""
    params = tmp_path / "shared.yaml"
    params.write_text("sim:\n  ros__parameters:\n    scenario: {n_agents: -1}\n")
    assert cli.main(["robot", "--no-record", "--params", str(params)]) == 2
    assert "scenario.n_agents" in capsys.readouterr().err
    params.write_text("sim:\n  ros__parameters:\n    scenario: {n_agents: 30}\n")
    merged = cli.resolve_parameters(
        cli.get_scenario("paper-20"),
        cli.StackParams(),
        cli.STACK_NODES,
        sim_time=False,
        user_files=[params],
    )
    assert set(merged) == set(cli.STACK_NODES)


def test_the_module_exits_2_before_starting_anything(tmp_path: Path) -> None:
    params = tmp_path / "bad.yaml"
    params.write_text("safety:\n  ros__parameters:\n    ssa: {eta: -1.0}\n")
    runs = tmp_path / "runs"
    done = subprocess.run(
        [sys.executable, "-m", "hdagap_bringup", "--params", str(params), "--runs-dir", str(runs)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done.stderr
    assert "parameter 'ssa.eta' of node 'safety' (in " in done.stderr
    assert "bad.yaml): must be > 0, got -1.0" in done.stderr
    assert "starting" not in done.stdout  # the orchestrator's first line
    assert not runs.exists()
