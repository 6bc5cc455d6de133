"""The process orchestrator: the graph's nodes as child processes, one run at a time.

There is no ``ros2 launch`` here, so this module does its job: it resolves and writes the
parameters (one ROS 2 parameter file for every node, kept beside the recording), starts each node
as ``python -m <module> --ros-args --params-file ...`` with its own log file, watches them and the
robot (a one-line live status), and shuts the graph down in order:

1. the simulator (if running) and the stack nodes get SIGINT, then SIGTERM, then SIGKILL;
2. a zero ``/cmd_vel`` goes out (the safety node sends one too when it stops);
3. the recorder gets SIGINT last, so it closes the MCAP with everything in it;
4. Fast DDS shared-memory files that killed children left in ``/dev/shm`` are removed.

Children run in their own sessions (a terminal's Ctrl-C reaches the orchestrator only, which
stops them in this order) and die with it (``PR_SET_PDEATHSIG``), so none is left orphaned. A
child that exits unexpectedly is noticed within :data:`POLL_PERIOD_S` (plus the handling of what
arrived meanwhile), reported by name at once, and the orchestrator's own node sends the robot a
zero ``/cmd_vel`` straight away, before the shutdown above (if the safety node is the one that
died, nothing else would); the run ends with :data:`EXIT_NODE_FAILED`.

Environment of the children: ``ROS_DOMAIN_ID`` (given, inherited, or a free one reserved the
``domain_coordinator`` way), ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (``LOCALHOST`` unless set),
``ROS_LOG_DIR`` in the run folder, one BLAS thread each.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, TextIO

import domain_coordinator
import numpy as np
import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float64, String

from hdagap_bringup.graph import NODES, STATS_TOPIC, SUBSCRIPTIONS, FlatParams, dump_parameters
from hdagap_bringup.jsonio import read_run_result
from hdagap_bringup.node_runtime import StopFlag, qos_for
from hdagap_msgs_py import codecs
from hdagap_msgs_py.topics import (
    CLEARANCE,
    CMD_VEL,
    ODOM,
    RELIABLE_QOS,
    TOPICS_BY_NAME,
    TRACKS,
)
from hdagap_msgs_py.types import RobotState

EXIT_OK = 0
EXIT_EPISODE_FAILED = 1
EXIT_BAD_CONFIG = 2
EXIT_NODE_FAILED = 3
EXIT_INTERRUPTED = 130

START_ORDER = ("recorder", "tracking", "safety", "uncertainty", "planner", "sim")
"""The recorder first (it must hear the first step), the simulator last (it waits for the rest).
The safety node before the uncertainty node and the planner, which read the tracks too: started
so, the scan -> ``/cmd_vel`` latency measured lower (``--lockstep --seed 0``, five alternating
runs each: p50 4.75 against 5.10 ms)."""

REPLAY_STARTUP_TIMEOUT_S = 120.0
"""How long a replay waits for the live stack's nodes (imports take long on a busy machine)."""

POLL_PERIOD_S = 0.05
"""The orchestrator's turn: every period it looks at the children, takes the monitor's messages
and updates the status line. Bounds how long a node's death goes unnoticed (plus the time to
handle what arrived meanwhile)."""

CMD_HISTORY = 100
"""The monitor's ``/cmd_vel`` history: the commands of a turn, counted at its end (2000 per
second would fill it)."""

SIGINT_GRACE_S = 5.0
SIGTERM_GRACE_S = 3.0

SHM_DIR = Path("/dev/shm")


class StartupTimeoutError(RuntimeError):
    """The graph did not come up in time."""


# --- Fast DDS shared memory ---------------------------------------------------------------------


def fastdds_shm_names(shm_dir: Path = SHM_DIR) -> set[str]:
    """Names of the Fast DDS files in ``shm_dir`` (segments, ports, their locks, data sharing)."""
    try:
        return {
            p.name
            for p in shm_dir.iterdir()
            if p.name.startswith(("fastrtps_", "sem.fastrtps_", "fast_datasharing_"))
        }
    except OSError:
        return set()


def _lock_is_free(path: Path) -> bool:
    """Whether nobody holds ``path``'s flock: Fast DDS keeps a segment's ``_el`` file locked
    for as long as its owner lives."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return True
    finally:
        os.close(fd)


def _datasharing_pid16(name: str) -> int | None:
    """Low 16 bits of the writer's pid in ``fast_datasharing_<guid prefix>_<entity>`` (bytes 4
    and 5 of the GUID prefix, little endian)."""
    try:
        prefix = name.removeprefix("fast_datasharing_").split("_")[0].split(".")
        return int(prefix[4], 16) | (int(prefix[5], 16) << 8)
    except (IndexError, ValueError):
        return None


def stale_fastdds_shm(
    candidates: set[str], dead_pids: Sequence[int], shm_dir: Path = SHM_DIR
) -> list[str]:
    """The Fast DDS files among ``candidates`` that no living process owns.

    A segment or port (``fastrtps_<id>``, ``fastrtps_port<n>``) is stale when its ``_el`` lock is
    free (with its ``_sl`` lock and ``sem.*_mutex``); a data-sharing segment when the pid in its
    name is one of ``dead_pids``. Only ``candidates`` (the files that appeared during a run) are
    considered, so the files of other users of the machine are left alone.
    """
    stale: list[str] = []
    dead16 = {pid & 0xFFFF for pid in dead_pids}
    for name in sorted(candidates):
        if name.startswith("fastrtps_") and name.endswith("_el"):
            base = name[: -len("_el")]
            if _lock_is_free(shm_dir / name):
                group = [base, f"{base}_el", f"{base}_sl", f"sem.{base}_mutex"]
                stale += [n for n in group if (shm_dir / n).exists()]
        elif name.startswith("fast_datasharing_") and _datasharing_pid16(name) in dead16:
            stale.append(name)
    return stale


def remove_stale_fastdds_shm(
    candidates: set[str], dead_pids: Sequence[int], shm_dir: Path = SHM_DIR
) -> list[str]:
    """Remove what :func:`stale_fastdds_shm` finds; returns the names removed."""
    return [n for n in stale_fastdds_shm(candidates, dead_pids, shm_dir) if _unlink(shm_dir / n)]


def _unlink(path: Path) -> bool:
    try:
        path.unlink()
    except OSError:
        return False
    return True


# --- ROS domain ----------------------------------------------------------------------------------


def child_processes(pid: int) -> dict[int, list[str]]:
    """The live child processes of ``pid`` (from ``/proc``): pid -> argv."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            if int(stat.rsplit(")", 1)[1].split()[1]) != pid:
                continue
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except (OSError, IndexError, ValueError):
            continue
        found[int(entry.name)] = [arg.decode() for arg in argv if arg]
    return found


@contextlib.contextmanager
def free_domain_id() -> Iterator[int]:
    """A ROS domain id in 1..100 that no other run holds, held until the context ends
    (``domain_coordinator``: a bound TCP port per id). Ids are tried in random order, so that
    parallel runs rarely contend for the same one.

    Raises:
        RuntimeError: every id is taken.
    """
    candidates = iter(random.sample(range(1, 101), 100))
    with domain_coordinator.domain_id(selector=lambda: next(candidates)) as domain_id:
        yield domain_id


@contextlib.contextmanager
def ros_domain(requested: int | None, *, default: int | None = None) -> Iterator[int]:
    """The domain of a run: ``requested``, else ``ROS_DOMAIN_ID``, else ``default``, else a free
    one (:func:`free_domain_id`), so that parallel runs on one machine never meet."""
    if requested is None and os.environ.get("ROS_DOMAIN_ID", "").strip():
        requested = int(os.environ["ROS_DOMAIN_ID"])
    if requested is None:
        requested = default
    if requested is not None:
        yield requested
        return
    with free_domain_id() as domain_id:
        yield domain_id


# --- child processes -----------------------------------------------------------------------------

_PR_SET_PDEATHSIG = 1
_libc = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def _die_with_parent() -> None:
    """In the child, before exec: get SIGTERM when the orchestrator dies."""
    if _libc is not None:
        _libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def describe_exit(returncode: int) -> str:
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exit code {returncode}"


@dataclass
class Child:
    """A node process."""

    name: str
    process: subprocess.Popen[bytes]
    log_path: Path
    returncode: int | None = None

    @property
    def pid(self) -> int:
        return self.process.pid

    def log_tail(self, lines: int = 12) -> str:
        try:
            text = self.log_path.read_text(errors="replace").rstrip().splitlines()
        except OSError:
            return ""
        return "\n".join(f"    {line}" for line in text[-lines:])


class Supervisor:
    """Starts, watches and stops the node processes of one run."""

    def __init__(self, env: Mapping[str, str], log_dir: Path) -> None:
        self.env = dict(env)
        self.log_dir = log_dir
        self.children: dict[str, Child] = {}
        self.shm_before = fastdds_shm_names()

    def start(self, name: str, argv: Sequence[str]) -> Child:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{name}.log"
        with log_path.open("wb") as log:
            process = subprocess.Popen(
                list(argv),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=self.env,
                start_new_session=True,
                preexec_fn=_die_with_parent,
            )
        child = Child(name, process, log_path)
        self.children[name] = child
        return child

    def poll(self) -> list[Child]:
        """Children that exited since the last call."""
        exited = []
        for child in self.children.values():
            if child.returncode is None and child.process.poll() is not None:
                child.returncode = child.process.returncode
                exited.append(child)
        return exited

    def running(self, names: Sequence[str] | None = None) -> list[Child]:
        chosen = (
            self.children.values()
            if names is None
            else [self.children[n] for n in names if n in self.children]
        )
        return [c for c in chosen if c.process.poll() is None]

    def stop(self, names: Sequence[str]) -> None:
        """SIGINT, wait, SIGTERM, wait, SIGKILL: the named children, together."""
        for sig, grace_s in ((signal.SIGINT, SIGINT_GRACE_S), (signal.SIGTERM, SIGTERM_GRACE_S)):
            alive = self.running(names)
            for child in alive:
                with contextlib.suppress(ProcessLookupError):
                    child.process.send_signal(sig)
            deadline = time.monotonic() + grace_s
            while self.running(names) and time.monotonic() < deadline:
                time.sleep(0.02)
        for child in self.running(names):
            with contextlib.suppress(ProcessLookupError):
                child.process.kill()
            child.process.wait()
        self.poll()

    def clean_shared_memory(self) -> list[str]:
        """Remove what killed children left in ``/dev/shm`` (call once all have exited)."""
        new = fastdds_shm_names() - self.shm_before
        return remove_stale_fastdds_shm(new, [c.pid for c in self.children.values()])


def node_argv(
    name: str,
    params_file: Path,
    remaps: Mapping[str, str],
    record: Path | None = None,
) -> list[str]:
    """The command line of a node process."""
    argv = [sys.executable, "-m", NODES[name].module]
    if name == "recorder":
        if record is None:
            raise ValueError("the recorder needs an output path")
        argv += ["--output", str(record)]
    argv += ["--ros-args", "--params-file", str(params_file)]
    for source, target in remaps.items():
        argv += ["-r", f"{source}:={target}"]
    return argv


def child_environment(domain_id: int, log_dir: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["ROS_LOG_DIR"] = str(log_dir / "ros")
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    # The machine's cores belong to the processes, not to BLAS threads inside each of them.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    return env


# --- live status ---------------------------------------------------------------------------------


def _terminal_columns() -> int:
    return shutil.get_terminal_size().columns


class StatusLine:
    """One line updated in place on a terminal (``\\r``, 5 times a second, cut to the terminal's
    width: a wrapped line could not be rewritten); otherwise (a log file, a pipe) a plain line
    every ``log_period_s``.

    Args:
        stream: where to write.
        enabled: ``False`` writes nothing.
        log_period_s: the period of the log lines when ``stream`` is not a terminal.
        clock: monotonic time, s (a parameter for tests).
        columns: the terminal's width (a parameter for tests).
    """

    def __init__(
        self,
        stream: TextIO,
        enabled: bool = True,
        log_period_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        columns: Callable[[], int] = _terminal_columns,
    ) -> None:
        self.stream = stream
        self.enabled = enabled
        self.tty = stream.isatty()
        self.period_s = 0.2 if self.tty else log_period_s
        self.clock = clock
        self.columns = columns
        self.last = -float("inf")
        self.width = 0

    def update(self, text: str, force: bool = False) -> None:
        now = self.clock()
        if not self.enabled or (not force and now - self.last < self.period_s):
            return
        self.last = now
        if self.tty:
            text = text[: max(self.columns() - 1, 1)]
            pad = max(self.width - len(text), 0)
            self.stream.write("\r" + text + " " * pad)
            self.width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty and self.width:
            self.stream.write("\n")
            self.stream.flush()
        self.width = 0


def track_clearance_m(robot_xy_m: tuple[float, float], tracks: np.ndarray) -> float | None:
    """What the robot knows of its clearance: nearest track centre minus the track's radius."""
    if not len(tracks):
        return None
    gaps = np.hypot(tracks["x"] - robot_xy_m[0], tracks["y"] - robot_xy_m[1]) - tracks["radius"]
    return float(gaps.min())


def status_text(
    label: str,
    odom: RobotState | None,
    goal_xy_m: tuple[float, float] | None,
    clearance: tuple[float, str] | None,
    node_stats: Mapping[str, Mapping[str, Any]],
) -> str:
    """The status line: sim (or robot) time, distance to the goal, clearance, planning time, the
    share of control steps whose command SSA modified, and solver or input trouble once seen.

    Args:
        label: what the run is.
        odom: the latest odometry.
        goal_xy_m: the goal, if known.
        clearance: ``(metres, source)``: ``true`` (the simulator's ground truth, for display
            only) or ``tracks`` (what the robot knows: nearest track minus its radius).
        node_stats: per node, its latest :func:`~hdagap_bringup.node_runtime.live_statistics`.
    """
    if odom is None:
        return f"{label} | waiting for {ODOM}"
    parts = [label, f"t {odom.stamp_s:7.1f} s"]
    if goal_xy_m is not None:
        distance = float(np.hypot(odom.x_m - goal_xy_m[0], odom.y_m - goal_xy_m[1]))
        parts.append(f"to goal {distance:.3f} m")
    if clearance is not None:
        parts.append(f"clearance {clearance[0]:+.3f} m ({clearance[1]})")
    plan_ms = node_stats.get("planner", {}).get("timings_ms", {}).get("plan_total", {})
    if plan_ms.get("recent_median") is not None:
        parts.append(f"plan {plan_ms['recent_median']:5.1f} ms")
    safety = node_stats.get("safety", {})
    steps = safety.get("timings_ms", {}).get("ssa", {}).get("n", 0)
    if steps:
        modified = safety.get("counters", {}).get("ssa_modified", 0)
        parts.append(f"SSA modified {100 * modified / steps:4.1f} % of {steps} steps")
    trouble = _trouble(node_stats)
    if trouble:
        parts.append(trouble)
    return " | ".join(parts)


_TROUBLE_COUNTERS = (
    ("safety", "ssa_infeasible", "SSA infeasible"),
    ("safety", "safety_escape", "escape"),
    ("safety", "stale_stop_steps", "stale stop"),
    ("planner", "cfs_failed", "CFS failed"),
)
"""Solver and input trouble shown in the status line once it has happened: (node, counter,
label), counted in steps (safety) or plans (planner)."""


def _trouble(node_stats: Mapping[str, Mapping[str, Any]]) -> str:
    counts = [
        (label, node_stats.get(node, {}).get("counters", {}).get(counter, 0))
        for node, counter, label in _TROUBLE_COUNTERS
    ]
    return ", ".join(f"{label} {n}" for label, n in counts if n)


# --- the orchestrator's own node ------------------------------------------------------------------


class Monitor:
    """The orchestrator's node (``bringup``): watches ``/odom``, ``/cmd_vel``, the clearance (the
    simulator's ``/hdagap/clearance``, else from ``/hdagap/tracks``) and the nodes' live statistics
    for the status line, and sends the zero ``/cmd_vel`` at the end. Its own rclpy context, no
    signal handlers. It handles what arrived when asked (:meth:`take`, once per turn of the
    orchestrator), not as it arrives.

    Args:
        domain_id: the graph's ROS domain.
        remaps: topic remappings of the run (``/odom`` and ``/cmd_vel`` are watched by them).
        goal_xy_m: the goal, for the status line's distance.
        watch_tracks: subscribe to the tracks, for the clearance the robot knows (``False`` when
            the simulator publishes the true one: a track table per step is not free to take).
    """

    def __init__(
        self,
        domain_id: int,
        remaps: Mapping[str, str],
        goal_xy_m: tuple[float, float] | None,
        watch_tracks: bool = True,
    ) -> None:
        self.context = Context()
        rclpy.init(
            context=self.context,
            domain_id=domain_id,
            signal_handler_options=SignalHandlerOptions.NO,
        )
        self.node = Node("bringup", context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.goal_xy_m = goal_xy_m
        self.events = 0
        self.commands = 0
        self.odom: RobotState | None = None
        self.true_clearance_m: float | None = None
        self.tracks_msg: PointCloud2 | None = None
        self.node_stats: dict[str, dict[str, Any]] = {}
        self.playback: Any = None
        self.cmd_topic = remaps.get(CMD_VEL, CMD_VEL)
        self.cmd_pub = self.node.create_publisher(
            Twist, self.cmd_topic, qos_for(CMD_VEL, role="writer")
        )
        self.node.create_subscription(
            Odometry, remaps.get(ODOM, ODOM), self._on_odom, qos_for(ODOM)
        )
        # The monitor takes its messages once per turn (POLL_PERIOD_S): every command of a turn
        # must still be in the history to be counted.
        self.node.create_subscription(
            Twist,
            self.cmd_topic,
            self._on_cmd,
            qos_for(CMD_VEL, replace(TOPICS_BY_NAME[CMD_VEL].qos, depth=CMD_HISTORY)),
        )
        self.node.create_subscription(Float64, CLEARANCE, self._on_clearance, qos_for(CLEARANCE))
        if watch_tracks:
            self.node.create_subscription(PointCloud2, TRACKS, self._on_tracks, qos_for(TRACKS))
        self.node.create_subscription(
            String, STATS_TOPIC, self._on_stats, qos_for(STATS_TOPIC, RELIABLE_QOS)
        )

    def _on_odom(self, msg: Odometry) -> None:
        self.events += 1
        self.odom = codecs.decode_odometry(msg)

    def _on_clearance(self, msg: Float64) -> None:
        self.events += 1
        self.true_clearance_m = msg.data

    def _on_tracks(self, msg: PointCloud2) -> None:
        self.events += 1
        # Decoded only when needed: the simulator's clearance, when there is one, is better.
        self.tracks_msg = msg

    def _on_stats(self, msg: String) -> None:
        self.events += 1
        with contextlib.suppress(ValueError, KeyError, TypeError):
            stats = json.loads(msg.data)
            self.node_stats[str(stats["node"])] = stats

    def _on_cmd(self, msg: Twist) -> None:
        self.events += 1
        self.commands += 1

    def take(self) -> None:
        """Handle every message that has arrived (without waiting for one)."""
        while True:
            before = self.events
            self.executor.spin_once(timeout_sec=0.0)
            if self.events == before:
                return

    def stack_ready(self, nodes: Sequence[str]) -> bool:
        """Whether every node's contract subscriptions are visible (it has finished starting)."""
        present = set(self.node.get_node_names())
        for name in nodes:
            if name not in present:
                return False
            topics = {t for t, _ in self.node.get_subscriber_names_and_types_by_node(name, "/")}
            if not set(SUBSCRIPTIONS.get(name, ())) <= topics:
                return False
        return True

    def clearance(self) -> tuple[float, str] | None:
        """The simulator's true clearance if it publishes one, else the tracks'."""
        if self.true_clearance_m is not None:
            return self.true_clearance_m, "true"
        if self.odom is None or self.tracks_msg is None:
            return None
        value = track_clearance_m(
            (self.odom.x_m, self.odom.y_m), codecs.decode_tracks(self.tracks_msg)
        )
        return None if value is None else (value, "tracks")

    def status_text(self, label: str) -> str:
        return status_text(label, self.odom, self.goal_xy_m, self.clearance(), self.node_stats)

    def send_zero_twist(self) -> None:
        """A zero ``/cmd_vel``, a few times over 0.1 s (reliable, but the link may be busy)."""
        for _ in range(3):
            self.cmd_pub.publish(Twist())
            self.executor.spin_once(timeout_sec=0.03)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


# --- one run -------------------------------------------------------------------------------------


@dataclass
class RunPlan:
    """Everything one run needs, resolved.

    Attributes:
        mode: ``sim`` (an episode), ``robot`` (live topics, until stopped) or ``replay`` (the
            stack against a recording's sensor inputs).
        params: resolved parameters of every node of the graph (all are written to the file).
        nodes: the nodes to start here (the rest may run on another machine).
        run_dir: logs, parameters, statistics and result (and, by default, the recording).
        record: the MCAP to write, or ``None``.
        keep_run_dir: ``False``: a scratch run folder, deleted after a clean run.
        remaps: topic remappings for every node (robot mode).
        domain_id: ``None``: inherited or a free one (see :func:`ros_domain`).
        default_domain_id: used when nothing is requested or inherited (robot: 0).
        goal_xy_m: for the status line.
        label: what the run is, for the status line and the summary.
        status: whether to show the live status line.
        replay: the recording to play and how (replay mode).
    """

    mode: Literal["sim", "robot", "replay"]
    params: dict[str, FlatParams]
    nodes: tuple[str, ...]
    run_dir: Path
    record: Path | None = None
    keep_run_dir: bool = True
    remaps: dict[str, str] = field(default_factory=dict)
    domain_id: int | None = None
    default_domain_id: int | None = None
    goal_xy_m: tuple[float, float] | None = None
    label: str = ""
    status: bool = True
    replay: ReplayPlan | None = None

    @property
    def params_file(self) -> Path:
        return self.run_dir / "params.yaml"

    @property
    def result_file(self) -> Path:
        return self.run_dir / "result.json"

    @property
    def log_dir(self) -> Path:
        return self.run_dir / "log"

    def stats_file(self, node: str) -> Path:
        return self.run_dir / "stats" / f"{node}.json"


@dataclass(frozen=True)
class ReplayPlan:
    """What to play: a recording, its speed, and which topics (``None``: all)."""

    path: Path
    rate: float = 1.0
    topics: tuple[str, ...] | None = None


@dataclass
class RunOutcome:
    """How a run ended.

    Attributes:
        exit_code: the process exit code the run stands for.
        result: the simulator's episode result (sim mode), if it finished.
        stats: per node, its compute times and counters.
        failure: why the run failed (a node's death, a timeout), if it did.
        interrupted: stopped by SIGINT / SIGTERM.
        commands: ``/cmd_vel`` messages the orchestrator saw.
        playback: the player's report (replay mode).
        wall_s: wall time of the run, s.
    """

    exit_code: int
    result: dict[str, Any] | None = None
    stats: dict[str, dict[str, Any]] = field(default_factory=dict)
    failure: str | None = None
    interrupted: bool = False
    commands: int = 0
    playback: Any = None
    wall_s: float = 0.0


_OWN_ENV = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR")


def run(plan: RunPlan, out: TextIO = sys.stdout, err: TextIO = sys.stderr) -> RunOutcome:
    """Start the graph, watch it until the episode ends (sim), the playback ends (replay), a
    signal (any mode) or a child's death, then stop it in order."""
    plan.run_dir.mkdir(parents=True, exist_ok=True)
    plan.params_file.write_text(dump_parameters(plan.params))
    stop = StopFlag()
    previous = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    stop.install()
    t0 = time.monotonic()
    saved_env = {var: os.environ.get(var) for var in _OWN_ENV}
    try:
        with ros_domain(plan.domain_id, default=plan.default_domain_id) as domain_id:
            outcome = _run_in_domain(plan, domain_id, stop, out, err)
    finally:
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGTERM, previous[1])
        for var, value in saved_env.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value
    outcome.wall_s = time.monotonic() - t0
    if not plan.keep_run_dir and outcome.exit_code in (EXIT_OK, EXIT_EPISODE_FAILED):
        shutil.rmtree(plan.run_dir, ignore_errors=True)
    return outcome


def _run_in_domain(
    plan: RunPlan, domain_id: int, stop: StopFlag, out: TextIO, err: TextIO
) -> RunOutcome:
    # The children are forked before this process creates a participant (a fork must not
    # inherit DDS threads).
    env = child_environment(domain_id, plan.log_dir)
    # This process's own participants (the monitor, the player) join the children's graph.
    os.environ.update({var: env[var] for var in _OWN_ENV})
    supervisor = Supervisor(env, plan.log_dir)
    status = StatusLine(out, plan.status)
    started = [n for n in START_ORDER if n in plan.nodes]
    if plan.status:
        where = f" -> {plan.record}" if plan.record else ""
        out.write(
            f"{plan.label}: starting {', '.join(started)} on ROS_DOMAIN_ID {domain_id}{where}\n"
        )
        out.flush()
    for name in started:
        supervisor.start(name, node_argv(name, plan.params_file, plan.remaps, plan.record))

    # With the simulator's true clearance, the status line needs no tracks.
    monitor = Monitor(domain_id, plan.remaps, plan.goal_xy_m, watch_tracks="sim" not in plan.nodes)
    failure: Child | None = None
    finished = False
    timeout: str | None = None
    try:
        if plan.mode == "replay" and plan.replay is not None:
            try:
                finished, failure = _play(
                    plan.replay, plan.remaps, supervisor, monitor, stop, status, plan, err
                )
            except StartupTimeoutError as exc:
                timeout = str(exc)
        else:
            while not stop.is_set:
                # A turn per period, not per message: the monitor would otherwise wake with
                # every step's odometry, command and clearance, on the cores the control loop
                # needs (it used as much CPU time as any node).
                time.sleep(POLL_PERIOD_S)
                monitor.take()
                for child in supervisor.poll():
                    if child.name == "sim" and child.returncode == 0:
                        finished = True
                    else:
                        failure = child
                if failure is not None:
                    _stop_the_robot(failure, monitor, err)
                if finished or failure is not None:
                    break
                status.update(monitor.status_text(plan.label))
    finally:
        status.close()
        supervisor.stop([n for n in started if n != "recorder"])
        time.sleep(0.05)
        monitor.take()
        commands = monitor.commands
        monitor.send_zero_twist()
        supervisor.stop(["recorder"])
        monitor.close()
        removed = supervisor.clean_shared_memory()
        if removed:
            err.write(f"removed {len(removed)} stale Fast DDS shared-memory files\n")

    outcome = RunOutcome(
        EXIT_OK,
        commands=commands,
        interrupted=stop.is_set and not finished,
        playback=monitor.playback,
    )
    outcome.stats = _read_stats(plan)
    if timeout is not None:
        outcome.exit_code, outcome.failure = EXIT_NODE_FAILED, timeout
        err.write(f"error: {timeout}; logs in {plan.log_dir}\n")
    elif failure is not None:
        outcome.exit_code = EXIT_NODE_FAILED
        outcome.failure = (
            f"node {failure.name!r} (pid {failure.pid}) {describe_exit(failure.returncode or 0)}"
        )
        err.write(f"error: {outcome.failure}; log {failure.log_path}:\n{failure.log_tail()}\n")
    elif outcome.interrupted:
        # Ctrl-C is how a run without an end of its own (a robot, a graph whose simulator runs
        # elsewhere) stops; it interrupts an episode or a playback.
        open_ended = plan.mode == "robot" or (plan.mode == "sim" and "sim" not in plan.nodes)
        outcome.exit_code = EXIT_OK if open_ended else EXIT_INTERRUPTED
    elif plan.mode == "sim":
        try:
            outcome.result = read_run_result(plan.result_file)
        except (OSError, ValueError):
            outcome.exit_code = EXIT_NODE_FAILED
            outcome.failure = f"the simulator wrote no result to {plan.result_file}"
            err.write(f"error: {outcome.failure}\n")
        else:
            success = outcome.result["outcome"] == "success"
            outcome.exit_code = EXIT_OK if success else EXIT_EPISODE_FAILED
    recorder = supervisor.children.get("recorder")
    if plan.record is not None and recorder is not None and recorder.returncode != 0:
        err.write(
            f"the recording {plan.record} was not closed (the recorder "
            f"{describe_exit(recorder.returncode or 0)}): it is readable up to its last complete "
            f"chunk; `python -m hdagap_bringup recover {plan.record} -o FIXED.mcap` makes a "
            "closed copy\n"
        )
    stopped_early = [c for c in supervisor.children.values() if c.returncode not in (0, None)]
    for child in stopped_early:
        if child is not failure and not outcome.interrupted and child.name != "recorder":
            err.write(
                f"warning: node {child.name!r} ended with {describe_exit(child.returncode or 0)}\n"
            )
    return outcome


def _stop_the_robot(failure: Child, monitor: Monitor, err: TextIO) -> None:
    """A node died: say so at once and send the robot a zero command before anything else.

    If the safety node is the one that died, this zero command is the last the robot gets; if
    another did, the safety node sends its own when it is stopped next.
    """
    err.write(
        f"node {failure.name!r} (pid {failure.pid}) {describe_exit(failure.returncode or 0)}: "
        f"sending a zero {monitor.cmd_topic} and stopping the graph\n"
    )
    err.flush()
    monitor.send_zero_twist()


def _play(
    replay: ReplayPlan,
    remaps: Mapping[str, str],
    supervisor: Supervisor,
    monitor: Monitor,
    stop: StopFlag,
    status: StatusLine,
    plan: RunPlan,
    err: TextIO,
) -> tuple[bool, Child | None]:
    """Play the recording while watching the children; returns ``(played to the end, failure)``."""
    from hdagap_bringup.player import play

    failure: list[Child] = []

    def should_stop() -> bool:
        monitor.take()
        for child in supervisor.poll():
            if not failure:
                _stop_the_robot(child, monitor, err)
            failure.append(child)
        status.update(monitor.status_text(plan.label))
        return stop.is_set or bool(failure)

    ros_args = ["--ros-args", *[a for s, t in remaps.items() for a in ("-r", f"{s}:={t}")]]
    # The stack's subscriptions must be up before the first message goes out.
    deadline = time.monotonic() + REPLAY_STARTUP_TIMEOUT_S
    while plan.nodes and not monitor.stack_ready(plan.nodes):
        if should_stop():
            return False, failure[0] if failure else None
        if time.monotonic() > deadline:
            raise StartupTimeoutError(
                f"the stack did not come up within {REPLAY_STARTUP_TIMEOUT_S:.0f} s"
            )
        time.sleep(0.05)
    report = play(
        replay.path,
        rate=replay.rate,
        topics=replay.topics,
        publish_clock=True,
        wait_for_subscribers_s=2.0,
        stop=should_stop,
        ros_args=ros_args,
    )
    monitor.playback = report
    return not (stop.is_set or failure), failure[0] if failure else None


def _read_stats(plan: RunPlan) -> dict[str, dict[str, Any]]:
    stats = {}
    for node in plan.nodes:
        path = plan.stats_file(node)
        with contextlib.suppress(OSError, ValueError):
            stats[node] = json.loads(path.read_text())
    return stats


def merge_node_stats(
    stats: Mapping[str, Mapping[str, Any]],
) -> tuple[dict[str, list[float]], dict[str, int]]:
    """All nodes' compute times (by module) and counters, as the in-process episode reports them."""
    timings: dict[str, list[float]] = {}
    counters: dict[str, int] = {}
    for node_stats in stats.values():
        for module, samples in node_stats.get("timings_s", {}).items():
            timings.setdefault(module, []).extend(samples)
        for name, value in node_stats.get("counters", {}).items():
            counters[name] = counters.get(name, 0) + int(value)
    return timings, counters
