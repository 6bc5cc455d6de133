"""The graph without processes: parameters and their files, the per-node cores, the orchestrator's
pure helpers (shared-memory clean-up), and configuration errors (exit code 2, naming the
parameter)."""

from __future__ import annotations

import fcntl
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hdagap_bringup import cli, graph
from hdagap_bringup.cli import bench_stack_params, episode_sampling_parser, main
from hdagap_bringup.graph import STACK_NODES, ParameterError
from hdagap_bringup.orchestrator import describe_exit, node_argv, stale_fastdds_shm
from hdagap_bringup.stack import OdometryBuffer, PlanningCore, SafetyCore, StackParams
from hdagap_msgs_py.types import Plan, RobotState, empty_tracks
from hdagap_sim.scenarios import get_scenario

NODES = ("sim", "tracking", "uncertainty", "planner", "safety")


# --- parameters ----------------------------------------------------------------------------------


def test_flatten_and_rebuild_are_inverse() -> None:
    stack = StackParams.for_scenario(get_scenario("paper-50-holonomic"), "dagap")
    changed = replace(
        stack.planner, horizon_steps=12, gap=replace(stack.planner.gap, min_width_m=0.03)
    )
    flat = graph.flatten(changed, "planner.")
    assert flat["planner.gap.min_width_m"] == 0.03 and flat["planner.mode"] == "dagap"
    assert graph.rebuild(stack.planner, flat, "planner", "planner.") == changed
    scenario = get_scenario("paper-20").with_overrides(start_xy_m=(0.1, 0.2), n_agents=3)
    assert graph.scenario_of(graph.flatten(scenario, "scenario.")) == scenario


def test_none_valued_parameters_stay_unset() -> None:
    flat = graph.default_parameters("safety")
    assert flat["ssa.control_weights"] is None
    assert "control_weights" not in graph.dump_parameters({"safety": flat})
    _, _, ssa = graph.safety_params({**flat, "ssa.control_weights": [2.0, 3.0]})
    assert ssa.control_weights == (2.0, 3.0)


@pytest.mark.parametrize("node", NODES)
def test_every_node_accepts_its_defaults(node: str) -> None:
    graph.check_node(node, graph.default_parameters(node))


@pytest.mark.parametrize("node", NODES)
def test_shipped_parameter_files_are_the_defaults(node: str) -> None:
    path = graph.PARAMS_DIR / f"{node}.yaml"
    assert path.read_text() == graph.default_parameter_file(node), f"regenerate {path}"
    assert graph.load_parameters(path) == {
        node: {k: v for k, v in graph.default_parameters(node).items() if v is not None}
    }


def test_parameter_file_round_trip(tmp_path: Path) -> None:
    scenario = get_scenario("paper-20")
    params = {
        n: graph.node_parameters(scenario, StackParams.for_scenario(scenario), n) for n in NODES
    }
    path = tmp_path / "params.yaml"
    path.write_text(graph.dump_parameters(params))
    loaded = graph.load_parameters(path)
    for node in NODES:
        assert loaded[node] == {k: v for k, v in params[node].items() if v is not None}


def test_merge_checks_names_and_types(tmp_path: Path) -> None:
    base = {n: graph.default_parameters(n) for n in ("planner", "safety")}
    merged = graph.merge_parameters(
        base,
        [
            {
                "planner": {"planner.v_max_mps": 1, "schedule.latency_steps": 3},
                "*": {"use_sim_time": True},
            }
        ],
    )
    assert merged["planner"]["planner.v_max_mps"] == 1.0 and isinstance(
        merged["planner"]["planner.v_max_mps"], float
    )
    assert merged["planner"]["schedule.latency_steps"] == 3
    assert merged["safety"]["use_sim_time"] is True
    for bad, name in (
        ({"planner": {"planner.nope": 1.0}}, "planner.nope"),
        ({"planner": {"schedule.latency_steps": 2.5}}, "schedule.latency_steps"),
        ({"planner": {"lockstep": 1}}, "lockstep"),
        ({"safety": {"ssa.control_weights": [1.0, "x"]}}, "ssa.control_weights"),
        ({"nodename": {"a": 1}}, "*"),
    ):
        with pytest.raises(graph.ParameterError) as err:
            graph.merge_parameters(base, [bad])
        assert err.value.name == name


def test_graph_checks_catch_disagreeing_nodes() -> None:
    params = {n: graph.default_parameters(n) for n in NODES}
    graph.check_graph(params, lockstep=True)
    with pytest.raises(graph.ParameterError, match="latency_steps"):
        graph.check_graph(
            {**params, "planner": {**params["planner"], "schedule.latency_steps": 0}}, True
        )
    graph.check_graph(
        {**params, "planner": {**params["planner"], "schedule.latency_steps": 0}}, False
    )
    with pytest.raises(graph.ParameterError, match=r"uncertainty\.dt_s"):
        graph.check_graph(
            {**params, "uncertainty": {**params["uncertainty"], "uncertainty.dt_s": 0.2}}, False
        )
    with pytest.raises(graph.ParameterError, match="goal_source"):
        graph.check_node("planner", {**params["planner"], "goal_source": "sky"})


def test_load_parameters_rejects_other_files(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text("tracking:\n  detector: {}\n")
    with pytest.raises(graph.ParameterError, match="ros__parameters"):
        graph.load_parameters(path)
    with pytest.raises(graph.ParameterError, match="cannot read"):
        graph.load_parameters(tmp_path / "missing.yaml")


# --- command line errors (no process is started) -------------------------------------------------


@pytest.mark.parametrize(
    ("text", "named"),
    [
        (
            "planner:\n  ros__parameters:\n    planner:\n      horizon_step: 3\n",
            "planner.horizon_step",
        ),
        ("safety:\n  ros__parameters:\n    ssa:\n      eta: fast\n", "ssa.eta"),
        ("sim:\n  ros__parameters:\n    scenario:\n      n_agents: -4\n", "n_agents"),
        ("planner:\n  ros__parameters:\n    schedule:\n      latency_steps: 0\n", "latency_steps"),
    ],
)
def test_bad_parameter_files_exit_2_naming_the_parameter(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, named: str
) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert main(["--lockstep", "--no-record", "--params", str(path)]) == 2
    assert named in capsys.readouterr().err


def test_bad_flags_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--nodes", "sim,navigator", "--no-record"]) == 2
    assert "--nodes" in capsys.readouterr().err
    existing = tmp_path / "run.mcap"
    existing.write_bytes(b"")
    assert main(["--record", str(existing)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["--scenario", "paper-7", "--no-record"]) == 2
    assert "unknown scenario" in capsys.readouterr().err
    assert main(["--rate", "0", "--no-record"]) == 2
    assert main(["replay", str(tmp_path / "none.mcap")]) == 2
    capsys.readouterr()
    robot = tmp_path / "robot.yaml"
    robot.write_text("safety:\n  ros__parameters:\n    robot:\n      v_max_mps: 0.05\n")
    assert main(["bench", "--episodes", "1", "--params", str(robot)]) == 2
    assert "robot.v_max_mps" in capsys.readouterr().err


def test_in_process_bench_applies_parameter_files(tmp_path: Path) -> None:
    scenario = get_scenario("paper-50")
    path = tmp_path / "params.yaml"
    path.write_text(
        "safety:\n  ros__parameters:\n    ssa:\n      d_min_m: 0.12\n"
        "planner:\n  ros__parameters:\n    schedule:\n      latency_steps: 3\n"
    )
    stack = bench_stack_params(scenario, "dagap", [path])
    default = StackParams.for_scenario(scenario, "dagap")
    assert stack.ssa.d_min_m == 0.12
    assert stack.schedule.latency_steps == 3
    assert stack == replace(
        default,
        ssa=replace(default.ssa, d_min_m=0.12),
        schedule=replace(default.schedule, latency_steps=3),
    )
    assert bench_stack_params(scenario, "full", []) == StackParams.for_scenario(scenario, "full")
    path.write_text("planner:\n  ros__parameters:\n    planner:\n      mode: sgap\n")
    with pytest.raises(ParameterError, match=r"planner\.mode"):
        bench_stack_params(scenario, "full", [path])


def test_evaluation_scripts_parse_episodes_seed_and_repeated_parameter_files() -> None:
    parser = episode_sampling_parser("What the script measures.\n\nMore.", "eth", 30)
    assert parser.description == "What the script measures."
    defaults = parser.parse_args([])
    assert (defaults.scenario, defaults.episodes, defaults.seed, defaults.max_steps) == (
        "eth",
        30,
        99,
        800,
    )
    assert defaults.params == []
    args = parser.parse_args(
        ["--scenario", "hotel", "--seed", "3", "--params", "a.yaml", "--params", "b.yaml"]
    )
    assert (args.scenario, args.seed) == ("hotel", 3)
    assert args.params == [Path("a.yaml"), Path("b.yaml")]
    with pytest.raises(SystemExit):
        parser.parse_args(["--episodes", "four"])


def test_node_command_lines(tmp_path: Path) -> None:
    params = tmp_path / "params.yaml"
    argv = node_argv("tracking", params, {"/scan": "/robot/scan"})
    assert argv[1:3] == ["-m", "hdagap_tracking.node"]
    assert argv[3:] == ["--ros-args", "--params-file", str(params), "-r", "/scan:=/robot/scan"]
    assert node_argv("recorder", params, {}, tmp_path / "r.mcap")[3:5] == [
        "--output",
        str(tmp_path / "r.mcap"),
    ]
    assert describe_exit(-9) == "killed by SIGKILL" and describe_exit(3) == "exit code 3"


# --- cores ---------------------------------------------------------------------------------------


def state(t_s: float, x: float = 0.0) -> RobotState:
    return RobotState(x, 0.0, 0.0, 0.0, 0.0, stamp_s=t_s)


def test_odometry_pairs_the_state_of_the_stamp() -> None:
    buffer = OdometryBuffer()
    assert buffer.pair(0.1) is None
    buffer.add(state(0.0, 1.0))
    assert buffer.pair(0.1) is None  # odometry of 0.1 may still come
    assert buffer.at_or_before(0.1) == state(0.0, 1.0)
    buffer.add(state(0.1, 2.0))
    buffer.add(state(0.2, 3.0))
    assert buffer.pair(0.1) == state(0.1, 2.0)
    assert buffer.pair(0.15) == state(0.1, 2.0)
    assert buffer.at_or_before(-1.0) is None and buffer.latest == state(0.2, 3.0)


def test_safety_adopts_a_plan_at_its_stamp() -> None:
    scenario = get_scenario("paper-20")
    p = StackParams.for_scenario(scenario)
    core = SafetyCore(scenario.make_robot_model(), p.reference, p.ssa, 0.1, goal_xy_m=(0.35, 0.95))
    plan = Plan(stamp_s=0.5, dt_s=0.1, positions_m=np.zeros((31, 2)))
    core.offer(plan)
    for k in range(5):
        core.step(k / 10, state(k / 10), empty_tracks())
        assert core.active_plan is None, k
    core.step(0.5, state(0.5), empty_tracks())
    assert core.active_plan is plan
    later = Plan(stamp_s=1.0, dt_s=0.1, positions_m=np.ones((31, 2)))
    newest = Plan(stamp_s=1.1, dt_s=0.1, positions_m=np.ones((31, 2)))
    core.offer(newest)
    core.offer(later)
    core.step(1.2, state(1.2), empty_tracks())
    assert core.active_plan is newest


def test_planning_core_counts_steps_by_time_and_delivers_after_the_latency() -> None:
    scenario = get_scenario("paper-20")
    p = StackParams.for_scenario(scenario)
    core = PlanningCore(p.planner, p.schedule, scenario.goal_xy_m)
    assert core.step_index(0.30000000000000004) == 3 == core.step_index(0.3)
    from hdagap_tracking.uncertainty import robust_safe_distances

    started = []
    for k in range(12):
        t = k / 10
        safe = robust_safe_distances(empty_tracks(), p.uncertainty, t) if core.due(t) else None
        result = core.step(t, RobotState(0.0, -1.0, np.pi / 2, 0.0, 0.0, t), empty_tracks(), safe)
        if result is not None:
            started.append(k)
            assert result.plan.stamp_s == pytest.approx(t + 0.5)
        if k < 5:
            assert core.active_plan is None
    assert started == [0, 5, 10]
    assert core.active_plan is not None and core.active_plan.stamp_s == pytest.approx(1.0)
    with pytest.raises(ValueError, match="safe distances"):
        PlanningCore(p.planner, p.schedule, None).step(0.0, state(0.0), empty_tracks(), None)


# --- shared memory -------------------------------------------------------------------------------


def test_stale_fastdds_files_are_found_and_live_ones_kept(tmp_path: Path) -> None:
    for name in (
        "fastrtps_0123456789abcdef",
        "fastrtps_0123456789abcdef_el",
        "fastrtps_fedcba9876543210",
        "fastrtps_fedcba9876543210_el",
        "fastrtps_port7411",
        "fastrtps_port7411_el",
        "fastrtps_port7411_sl",
        "sem.fastrtps_port7411_mutex",
        "fast_datasharing_01.0f.40.ec.39.30.af.24.00.00.00.00_0.0.14.3",
        "fast_datasharing_01.0f.40.ec.26.00.af.24.00.00.00.00_0.0.14.3",
    ):
        (tmp_path / name).write_bytes(b"")
    held = os.open(tmp_path / "fastrtps_fedcba9876543210_el", os.O_RDONLY)
    fcntl.flock(held, fcntl.LOCK_EX)  # a living owner
    try:
        names = {p.name for p in tmp_path.iterdir()}
        stale = stale_fastdds_shm(names, dead_pids=[0x3039], shm_dir=tmp_path)  # pid 12345
    finally:
        os.close(held)
    assert sorted(stale) == sorted(
        [
            "fastrtps_0123456789abcdef",
            "fastrtps_0123456789abcdef_el",
            "fastrtps_port7411",
            "fastrtps_port7411_el",
            "fastrtps_port7411_sl",
            "sem.fastrtps_port7411_mutex",
            "fast_datasharing_01.0f.40.ec.39.30.af.24.00.00.00.00_0.0.14.3",
        ]
    )


def test_a_scenario_stack_profile_reaches_the_in_process_stack_and_the_nodes() -> None:
    from hdagap_bringup.graph import node_parameters
    from hdagap_bringup.stack import STACK_PROFILES, StackParams
    from hdagap_sim.scenarios import get_scenario

    eth = get_scenario("eth")
    stack = StackParams.for_scenario(eth)
    assert stack.detector.agent_radius_m == 0.3 == stack.tracker.agent_radius_m
    assert stack.detector.range_noise_sigma_m == 0.02
    assert stack.planner.v_max_mps == 1.0 and stack.ssa == STACK_PROFILES["human"].ssa
    tracking = node_parameters(eth, stack, "tracking")
    assert tracking["detector.agent_radius_m"] == 0.3
    human = STACK_PROFILES["human"]
    assert tracking["detector.jump_threshold_m"] == human.detector.jump_threshold_m
    assert node_parameters(eth, stack, "safety")["ssa.d_min_m"] == stack.ssa.d_min_m
    assert node_parameters(eth, stack, "sim")["scenario.crowd"] == "eth"
    # The paper profile is the stack's own defaults.
    paper = StackParams.for_scenario(get_scenario("paper-50"))
    assert paper.ssa == StackParams().ssa and paper.planner.gap == StackParams().planner.gap


@pytest.mark.parametrize("command", [["robot"], ["replay", "run.mcap", "--live-stack"]])
def test_robot_and_live_replay_run_the_stack_of_the_scenario_given(command: list[str]) -> None:
    # A human-scale robot among people needs the human profile, not the paper's 0.02 m/s.
    parsed = cli.build_parser().parse_args([*command, "--scenario", "eth"])
    scenario = cli._stack_scenario(parsed)
    params = cli.resolve_parameters(
        scenario, StackParams.for_scenario(scenario, parsed.mode), STACK_NODES, sim_time=False
    )
    assert params["safety"]["robot.v_max_mps"] == pytest.approx(1.0)
    assert params["tracking"]["detector.agent_radius_m"] == pytest.approx(0.3)
    default = cli._stack_scenario(cli.build_parser().parse_args(command))
    assert default.name == "paper-20" and default.v_max_mps == pytest.approx(0.02)


def test_the_simulator_waits_until_the_recorder_matched_every_writer_of_the_graph() -> None:
    nodes = (*STACK_NODES, "recorder")
    own = ("/clock", "/odom", "/scan", "/goal_pose")
    everything = dict.fromkeys(
        ("/clock", "/odom", "/scan", "/goal_pose", "/hdagap/tracks", "/hdagap/plan"), 1
    ) | {"/hdagap/safe_distances": 1, "/cmd_vel": 2, "/hdagap/markers": 0}
    assert graph.unmatched_writers(None, nodes, own) == [
        "the recorder's report on /hdagap/readers_matched"
    ]
    # More writers than the graph's own (the orchestrator's /cmd_vel) and an optional one absent
    # (no markers) are fine.
    assert graph.unmatched_writers(everything, nodes, own) == []
    late = everything | {"/hdagap/safe_distances": 0, "/scan": 0}
    assert graph.unmatched_writers(late, nodes, own) == [
        "1 writer(s) of /scan not matched by the recorder",
        "1 writer(s) of /hdagap/safe_distances not matched by the recorder",
    ]
    # Only what the recorder records, and only the writers of the nodes that were started.
    assert graph.unmatched_writers({"/scan": 1}, nodes, own) == []
    assert graph.unmatched_writers(late, ("tracking", "recorder"), own) == [
        "1 writer(s) of /scan not matched by the recorder"
    ]


def test_the_simulator_waits_until_every_node_matched_the_writers_it_reads() -> None:
    nodes = (*STACK_NODES, "recorder")
    own = ("/clock", "/odom", "/scan", "/goal_pose")
    everything = {
        "tracking": {"/scan": 1, "/odom": 1},
        "uncertainty": {"/hdagap/tracks": 1},
        "planner": {
            "/hdagap/tracks": 1,
            "/hdagap/safe_distances": 1,
            "/odom": 1,
            "/goal_pose": 1,
        },
        # The orchestrator's own /cmd_vel writer is one more: fine.
        "safety": {"/hdagap/plan": 1, "/hdagap/tracks": 1, "/odom": 2, "/goal_pose": 1},
    }
    assert graph.unmatched_readers(everything, nodes, own) == []
    # The safety node up and reporting, but its plan reader not matched with the planner yet:
    # the planner's first plans would be lost to it.
    late = everything | {"safety": everything["safety"] | {"/hdagap/plan": 0}}
    assert graph.unmatched_readers(late, nodes, own) == [
        "safety has matched 0 of 1 writer(s) of /hdagap/plan"
    ]
    silent = {k: v for k, v in everything.items() if k != "uncertainty"}
    assert graph.unmatched_readers(silent, nodes, own) == [
        "uncertainty's report on /hdagap/readers_matched"
    ]
    # Without the planner nothing writes plans, and no one waits for them.
    assert graph.unmatched_readers(late, ("tracking", "safety"), own) == []
