"""The node graph through real processes and DDS (issue 3, tests a, b, c and e).

Every test runs ``python -m hdagap_bringup`` as a subprocess on a ROS_DOMAIN_ID of its own (held
the ``domain_coordinator`` way for the test's duration), with a bounded timeout. A fixture node,
when a test needs one, lives in this process in its own rclpy context.

The lockstep episode starts paper-20 closer to the goal (a parameter-file override of the
simulator's ``scenario.start_xy_m``) to keep it to a few hundred steps.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import Twist
from mcap.reader import make_reader
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan

from hdagap_bringup.cli import main
from hdagap_bringup.episode import run_episode
from hdagap_bringup.node_runtime import qos_for
from hdagap_bringup.orchestrator import (
    child_processes,
    fastdds_shm_names,
    free_domain_id,
    stale_fastdds_shm,
)
from hdagap_bringup.stack import StackParams
from hdagap_msgs_py import codecs
from hdagap_msgs_py.topics import CMD_VEL, ODOM, PLAN, SCAN, TOPICS
from hdagap_msgs_py.types import LaserScanData, RobotState
from hdagap_msgs_py.wire import ns_from_s
from hdagap_sim.scenarios import get_scenario

SEED = 3
START_XY_M = (0.35, 0.35)
EPISODE_TIMEOUT_S = 150.0


@pytest.fixture
def domain_id() -> Iterator[int]:
    with free_domain_id() as d:
        yield d


def graph_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def bringup(args: list[str], domain_id: int, **kwargs: Any) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "hdagap_bringup", *args],
        env=graph_env(domain_id),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        **kwargs,
    )


def finish(process: subprocess.Popen[str], timeout_s: float) -> tuple[int, str, str]:
    try:
        out, err = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        out, err = process.communicate()
        pytest.fail(f"bringup did not finish within {timeout_s} s:\n{out}\n{err}")
    return process.returncode, out, err


def children_of(pid: int) -> dict[int, str]:
    """Child processes of ``pid``: pid -> command line."""
    return {child: " ".join(argv) for child, argv in child_processes(pid).items()}


def domain_ports(names: set[str], domain_id: int) -> set[str]:
    """The Fast DDS shared-memory port files of a domain (ports 7400 + 250 d ... + 249)."""
    lo = 7400 + 250 * domain_id
    ports = set()
    for name in names:
        match = re.fullmatch(r"(?:sem\.)?fastrtps_port(\d+)(?:_el|_sl|_mutex)?", name)
        if match and lo <= int(match.group(1)) < lo + 250:
            ports.add(name)
    return ports


def alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@dataclass
class FixtureNode:
    """A node in this process, in its own context on the test's domain."""

    context: Context
    node: Node
    executor: SingleThreadedExecutor

    def spin_until(
        self,
        condition: Callable[[], bool],
        timeout_s: float,
        step: Callable[[], None] | None = None,
    ) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if step is not None:
                step()
            self.executor.spin_once(timeout_sec=0.05)
            if condition():
                return True
        return False


@pytest.fixture
def fixture_node(domain_id: int) -> Iterator[FixtureNode]:
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    context = Context()
    rclpy.init(context=context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("test_fixture", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    yield FixtureNode(context, node, executor)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=context)


# --- (a) and (b): one lockstep episode -----------------------------------------------------------


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    folder = tmp_path_factory.mktemp("lockstep")
    overrides = folder / "short.yaml"
    overrides.write_text(
        "sim:\n  ros__parameters:\n    scenario:\n"
        f"      start_xy_m: [{START_XY_M[0]}, {START_XY_M[1]}]\n"
    )
    record = folder / "run" / "run.mcap"
    shm_before = fastdds_shm_names()
    with free_domain_id() as d:
        t0 = time.monotonic()
        process = bringup(
            [
                "--lockstep",
                "--seed",
                str(SEED),
                "--params",
                str(overrides),
                "--record",
                str(record),
            ],
            d,
        )
        code, out, err = finish(process, EPISODE_TIMEOUT_S)
        wall_s = time.monotonic() - t0
    return {
        "code": code,
        "out": out,
        "err": err,
        "record": record,
        "result": json.loads((record.parent / "result.json").read_text())
        if code in (0, 1)
        else None,
        "wall_s": wall_s,
        "shm_new": fastdds_shm_names() - shm_before,
        "domain_id": d,
    }


def test_lockstep_episode_reaches_the_goal_and_records_every_topic(
    lockstep_run: dict[str, Any],
) -> None:
    assert lockstep_run["code"] == 0, lockstep_run["out"] + lockstep_run["err"]
    result = lockstep_run["result"]
    assert result["outcome"] == "success" and result["min_clearance_m"] > 0
    assert "success after" in lockstep_run["out"] and "recording:" in lockstep_run["out"]
    steps, repeats = result["steps"], result["repeated_steps"]
    # A step published again (lost in discovery, or slow) is not timed.
    assert steps - repeats <= len(result["latency_s"]) <= steps

    record = lockstep_run["record"]
    params = (record.parent / "params.yaml").read_text()
    assert (
        f"start_xy_m: [{START_XY_M[0]}, {START_XY_M[1]}]" in params and "lockstep: true" in params
    )
    with AnyReader([record]) as reader:
        counts: dict[str, int] = {}
        for connection in reader.connections:
            counts[connection.topic] = counts.get(connection.topic, 0) + connection.msgcount
        last_cmd = None
        for connection, _, raw in reader.messages(
            [c for c in reader.connections if c.topic == CMD_VEL]
        ):
            last_cmd = reader.deserialize(raw, connection.msgtype)
    assert set(counts) == {t.name for t in TOPICS} | {"/tf"}
    # A repeated step is published (and answered, and recorded) again.
    per_step = steps + repeats
    for topic in ("/scan", "/odom", "/clock", "/tf", "/hdagap/ground_truth", "/hdagap/clearance"):
        assert steps <= counts[topic] <= per_step, topic
    # Tracking answers every copy of a repeated scan it receives, uncertainty every copy of the
    # tracks; under load these copies outnumber the simulator's repeats (seen once: 579
    # safe-distance tables for 504 steps + repeats). Twice the steps still catches a loop.
    for topic in ("/hdagap/tracks", "/hdagap/safe_distances"):
        assert steps <= counts[topic] <= 2 * per_step, topic
    # The recorder matched every writer before the first step (the simulator waits for that), so
    # it holds every table the uncertainty node sent: one per track table it received.
    stats = json.loads((record.parent / "stats" / "uncertainty.json").read_text())
    assert counts["/hdagap/safe_distances"] == len(stats["timings_s"]["uncertainty"])
    assert steps <= counts[CMD_VEL] <= per_step + 5  # plus the zero commands at shutdown
    assert steps / 6 <= counts["/hdagap/plan"] <= steps / 5 + 2 + repeats  # every 5 steps or more
    # Markers come with each plan (not each step), a repeated step's plan excepted.
    assert counts["/goal_pose"] == 1 and steps / 6 <= counts["/hdagap/markers"] <= counts[PLAN]
    assert last_cmd is not None and last_cmd.linear.x == 0.0 and last_cmd.angular.z == 0.0


def test_lockstep_graph_runs_the_in_process_episode_exactly(lockstep_run: dict[str, Any]) -> None:
    assert lockstep_run["code"] == 0, lockstep_run["err"]
    scenario = get_scenario("paper-20").with_overrides(start_xy_m=START_XY_M)
    episode = run_episode(scenario, SEED, StackParams.for_scenario(scenario), keep_trace=True)
    graph = np.array(lockstep_run["result"]["robot_xy_m"])
    assert episode.robot_xy_m is not None and graph.shape == episode.robot_xy_m.shape
    assert np.abs(graph - episode.robot_xy_m).max() <= 1e-6
    assert lockstep_run["result"]["steps"] == episode.steps
    assert lockstep_run["result"]["min_clearance_m"] == pytest.approx(
        episode.min_clearance_m, abs=1e-9
    )


def test_clean_shutdown_leaves_no_shared_memory(lockstep_run: dict[str, Any]) -> None:
    # Only this run's domain: other users of the machine come and go meanwhile.
    new_ports = domain_ports(lockstep_run["shm_new"], lockstep_run["domain_id"])
    assert stale_fastdds_shm(new_ports, []) == []


# --- the graph benchmark ------------------------------------------------------------------------

# eth without the SSA, seed 16: episode 0 collides (a converging trap, with the person hit in
# range and tracked all along), episode 1 succeeds; about 100 steps each.
GRAPH_BENCH_ARGS = [
    "bench",
    *("--scenario", "eth", "--mode", "dagap_cfs", "--episodes", "2", "--seed", "16"),
    "--no-progress",
]


def test_graph_benchmark_reports_the_in_process_episodes_and_their_failures(
    tmp_path: Path, domain_id: int
) -> None:
    graph_json, in_process_json = tmp_path / "graph.json", tmp_path / "in_process.json"
    process = bringup([*GRAPH_BENCH_ARGS, "--graph", "--json", str(graph_json)], domain_id)
    code, out, err = finish(process, 2 * EPISODE_TIMEOUT_S)
    assert code == 0, out + err
    assert main([*GRAPH_BENCH_ARGS, "--json", str(in_process_json)]) == 0
    graph, in_process = json.loads(graph_json.read_text()), json.loads(in_process_json.read_text())

    assert [e["outcome"] for e in graph["per_episode"]] == ["collision", "success"]
    for through_dds, direct in zip(graph["per_episode"], in_process["per_episode"], strict=True):
        assert through_dds.pop("min_clearance_m") == pytest.approx(
            direct.pop("min_clearance_m"), abs=1e-9
        )
        assert through_dds == direct
    # The simulator classified the collision from the tracks it read: without them the person
    # hit, within range, would have counted as a tracking miss.
    assert graph["per_episode"][0]["failure_mode"] == "converging_trap"
    assert graph["failure_modes"] == in_process["failure_modes"]
    assert (
        graph["people_hit"]
        == in_process["people_hit"]
        == {str(graph["per_episode"][0]["hit_agent_id"]): 1}
    )
    assert "collision converging_trap 1" in out


EMPTY_ETH_EPISODE_SEED = 148300281
"""Episode 0 of ``bench --scenario eth --seed 39``: 110 steps with nobody in the scene."""


def test_a_run_nobody_came_near_leaves_a_strict_result_json(
    tmp_path: Path, domain_id: int, strict_json_loads: Callable[[str], Any]
) -> None:
    # This eth episode's stretch of the recording has nobody in the scene: its closest
    # clearance is infinite, which Python's json would write as the non-JSON `Infinity`.
    record = tmp_path / "run" / "run.mcap"
    process = bringup(
        [
            *("--scenario", "eth", "--seed", str(EMPTY_ETH_EPISODE_SEED), "--lockstep"),
            *("--no-status", "--record", str(record)),
        ],
        domain_id,
    )
    code, out, err = finish(process, EPISODE_TIMEOUT_S)
    assert code == 0, out + err
    result = strict_json_loads((record.parent / "result.json").read_text())
    assert result["outcome"] == "success" and result["min_clearance_m"] is None
    assert "min clearance inf m" in out


# --- (c) robot mode ------------------------------------------------------------------------------


def test_robot_mode_drives_on_renamed_topics(domain_id: int, fixture_node: FixtureNode) -> None:
    topics = {"scan": "/robot/base_scan", "odom": "/robot/wheel_odom", "cmd": "/robot/cmd_vel"}
    node = fixture_node.node
    scan_pub = node.create_publisher(LaserScan, topics["scan"], qos_for(SCAN))
    odom_pub = node.create_publisher(Odometry, topics["odom"], qos_for(ODOM))
    commands: list[Twist] = []
    stray: list[Twist] = []
    node.create_subscription(Twist, topics["cmd"], commands.append, qos_for(CMD_VEL))
    node.create_subscription(Twist, CMD_VEL, stray.append, qos_for(CMD_VEL))
    process = bringup(
        [
            "robot",
            "--scan-topic",
            topics["scan"],
            "--odom-topic",
            topics["odom"],
            "--cmd-vel-topic",
            topics["cmd"],
            "--goal",
            "0.35",
            "0.95",
            "--no-record",
        ],
        domain_id,
    )
    ranges = np.full(360, np.inf)
    ranges[80:90] = 0.15  # an agent ahead on the left
    last_scan = [0.0]

    def publish_sensors() -> None:
        now_s = time.time()
        stamp_s = ns_from_s(now_s) / 1e9
        odom_pub.publish(
            codecs.encode_odometry(RobotState(0.0, -1.0, math.pi / 2, 0.0, 0.0, stamp_s))
        )
        if now_s - last_scan[0] >= 0.1:
            last_scan[0] = now_s
            scan = LaserScanData(stamp_s, -math.pi, 2 * math.pi / 360, 0.0, 0.2, ranges)
            scan_pub.publish(codecs.encode_scan(scan))

    try:
        moving = fixture_node.spin_until(
            lambda: any(c.linear.x > 0 for c in commands), 120.0, publish_sensors
        )
        assert moving, f"no forward /cmd_vel on {topics['cmd']} ({len(commands)} received)"
        process.send_signal(signal.SIGINT)
        fixture_node.spin_until(lambda: process.poll() is not None, 30.0)
        code, out, err = finish(process, 10.0)
        fixture_node.spin_until(lambda: False, 0.3)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert code == 0, out + err
    assert commands[-1].linear.x == 0.0 and commands[-1].angular.z == 0.0  # stopped at shutdown
    assert not stray, "something published on the unmapped /cmd_vel"
    assert f"{topics['cmd']} seen" in out


# --- (e) a child dies ----------------------------------------------------------------------------


class LineReader(threading.Thread):
    """Collects a pipe's lines with their arrival (wall) time."""

    def __init__(self, stream: Any) -> None:
        super().__init__(daemon=True)
        self.stream = stream
        self.lines: list[tuple[float, str]] = []

    def run(self) -> None:
        for line in self.stream:
            self.lines.append((time.time(), line))

    @property
    def text(self) -> str:
        return "".join(line for _, line in self.lines)


@pytest.mark.parametrize(
    ("victim", "module"),
    [("planner", "hdagap_planner.node"), ("safety", "hdagap_safety.node")],
)
def test_killed_child_stops_the_robot_and_ends_the_run_naming_it(
    domain_id: int, fixture_node: FixtureNode, tmp_path: Path, victim: str, module: str
) -> None:
    """SIGKILL of a stack node: the orchestrator says so at once, the robot's last command is a
    zero Twist (the orchestrator's own when the safety node is the one killed), the rest stops,
    the exit code is 3 naming the node, and the recording holds everything up to the kill."""
    clock_ns: list[int] = []
    commands: list[tuple[Twist, int]] = []  # with the publisher's source timestamp, ns
    fixture_node.node.create_subscription(
        Clock, "/clock", lambda m: clock_ns.append(codecs.decode_clock(m)), 10
    )
    fixture_node.node.create_subscription(
        Twist,
        CMD_VEL,
        lambda m, info: commands.append((m, info["source_timestamp"])),
        qos_for(CMD_VEL),
    )
    record = tmp_path / "run" / "run.mcap"
    shm_before = fastdds_shm_names()
    process = bringup(["--rate", "1", "--record", str(record), "--no-status"], domain_id)
    out, err = LineReader(process.stdout), LineReader(process.stderr)
    out.start()
    err.start()
    try:
        ran = fixture_node.spin_until(lambda: len(clock_ns) > 5, 120.0)
        # Once, in CI, no /clock came within 120 s; the graph's own output says why next time.
        assert ran, f"the simulation never ran ({len(clock_ns)} /clock seen):\n{out.text}{err.text}"
        children = children_of(process.pid)
        target = [pid for pid, cmd in children.items() if module in cmd]
        assert len(children) == 6 and len(target) == 1, children
        fixture_node.spin_until(lambda: False, 0.2)
        clock_at_kill_ns = max(clock_ns)
        killed_ns = time.time_ns()
        os.kill(target[0], signal.SIGKILL)
        assert fixture_node.spin_until(lambda: process.poll() is not None, 60.0), err.text
        fixture_node.spin_until(lambda: False, 0.3)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    out.join(5.0)
    err.join(5.0)
    assert process.returncode == 3, out.text + err.text
    assert f"error: node {victim!r}" in err.text and "SIGKILL" in err.text
    noticed = [t for t, line in err.lines if line.startswith(f"node {victim!r}")]
    assert noticed and "sending a zero /cmd_vel" in err.text
    print(f"{victim} killed: the orchestrator said so {noticed[0] - killed_ns / 1e9:.3f} s later")

    last, _ = commands[-1]
    assert (last.linear.x, last.linear.y, last.angular.z) == (0.0, 0.0, 0.0)
    after = [m for m, stamp_ns in commands if stamp_ns > killed_ns]
    if victim == "safety":
        # Only the orchestrator publishes /cmd_vel once the safety node is dead: all zero.
        assert after and all(m.linear.x == 0.0 and m.angular.z == 0.0 for m in after)
    assert not [pid for pid in children if alive(pid)], "orphaned node processes"
    new_ports = domain_ports(fastdds_shm_names() - shm_before, domain_id)
    assert stale_fastdds_shm(new_ports, list(children)) == []

    # The recorder was stopped last and closed the file: every reader reads it, up to the kill.
    with record.open("rb") as stream:
        mcap_reader = make_reader(stream, validate_crcs=True)
        assert mcap_reader.get_summary() is not None
        recorded = [(c.topic, m.log_time) for _, c, m in mcap_reader.iter_messages()]
    recorded_clock_ns = [t for topic, t in recorded if topic == "/clock"]
    assert max(recorded_clock_ns) >= clock_at_kill_ns
    with AnyReader([record]) as bag:
        cmd = [c for c in bag.connections if c.topic == CMD_VEL]
        twists = [bag.deserialize(raw, c.msgtype) for c, _, raw in bag.messages(connections=cmd)]
        assert bag.message_count == len(recorded)
    assert twists and twists[-1].linear.x == 0.0 and twists[-1].angular.z == 0.0
