"""What every node process of the graph shares: parameters, the spin loop, signals, statistics.

A node subclasses :class:`GraphNode`: it declares its parameters from
:func:`hdagap_bringup.graph.default_parameters`, stores what its callbacks receive, and does its
work in :meth:`GraphNode.poll`, which :func:`run_node` calls after every callback. The
loop is a plain ``spin_once`` loop on an ``EventsExecutor`` under our own SIGINT / SIGTERM flag
(rclpy's default signal path races under load): a signal, or a node that sets ``exit_code``,
ends it; then the node's :meth:`GraphNode.shutdown` runs (e.g. a zero ``/cmd_vel``), its
statistics are written, and the process exits with the node's code. While it runs, a summary of
the statistics goes out on :data:`~hdagap_bringup.graph.STATS_TOPIC` every
:data:`STATS_PERIOD_S` (wall time) for the orchestrator's status line.

Exit codes: 0 done, 2 bad configuration (naming the parameter), 3 failure at run time.
"""

from __future__ import annotations

import array
import json
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any, Literal, TypeVar

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.exceptions import ParameterException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from std_msgs.msg import String

from hdagap_bringup.graph import (
    STATS_TOPIC,
    FlatParams,
    ParameterError,
    Value,
    check_node,
    integer,
    number,
)
from hdagap_bringup.ros_types import MatchReport, qos_profile
from hdagap_bringup.scheduling import apply_process_affinity, apply_process_scheduling
from hdagap_msgs_py.topics import (
    RELIABLE_QOS,
    TOPICS_BY_NAME,
    QosSpec,
)

EXIT_OK = 0
EXIT_BAD_CONFIG = 2
EXIT_FAILURE = 3

POLL_PERIOD_S = 0.05
"""Longest wait of one loop turn: bounds the reaction to a signal and to time-outs."""

STATS_PERIOD_S = 1.0
"""Wall time between two live statistics messages of a node."""

MATCH_CHECK_PERIOD_S = 0.05
"""Wall time between two looks at how many writers a node's readers have matched."""

RECENT_SAMPLES = 20
"""Compute times a live statistics message summarises (the newest)."""

MsgT = TypeVar("MsgT")


class StopFlag:
    """Set by SIGINT or SIGTERM; the spin loop checks it."""

    def __init__(self) -> None:
        self.is_set = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.is_set = True

    def install(self) -> None:
        signal.signal(signal.SIGINT, self)
        signal.signal(signal.SIGTERM, self)


def _descriptor(default: Value) -> ParameterDescriptor:
    if default is None:
        return ParameterDescriptor(dynamic_typing=True)
    if isinstance(default, list):
        kind = (
            ParameterType.PARAMETER_STRING_ARRAY
            if default and isinstance(default[0], str)
            else ParameterType.PARAMETER_DOUBLE_ARRAY
        )
        return ParameterDescriptor(type=kind)
    return ParameterDescriptor()


def _plain(value: Any) -> Value:
    if isinstance(value, array.array | tuple):
        return list(value)
    return value  # type: ignore[no-any-return]


def live_statistics(node: str, statistics: dict[str, Any]) -> dict[str, Any]:
    """A small summary of :meth:`GraphNode.statistics`, cheap to make and to send each second.

    Returns:
        ``{"node", "timings_ms": {module: {"n", "recent_median"}}, "counters"}``: the number of
        samples so far and the median of the newest :data:`RECENT_SAMPLES`, ms.
    """
    timings = {}
    for module, samples in statistics.get("timings_s", {}).items():
        recent = samples[-RECENT_SAMPLES:]
        timings[module] = {
            "n": len(samples),
            "recent_median": round(1e3 * float(np.median(recent)), 4) if recent else None,
        }
    return {"node": node, "timings_ms": timings, "counters": dict(statistics.get("counters", {}))}


def qos_for(
    topic: str, spec: QosSpec | None = None, role: Literal["reader", "writer"] = "reader"
) -> QoSProfile:
    """The contract's QoS for a topic (or an explicit spec for a topic outside it)."""
    return qos_profile(spec if spec is not None else TOPICS_BY_NAME[topic].qos, role=role)


class GraphNode(Node):
    """A node of the graph: declared parameters, callbacks, a poll step, statistics.

    Attributes:
        params: the node's parameter values, by flat name (after ``--params-file``).
        exit_code: set to end the spin loop with this process exit code.
    """

    def __init__(self, name: str, defaults: FlatParams) -> None:
        """Create the node and declare its parameters.

        Raises:
            ParameterError: a parameter has the wrong type or fails the node's checks.
        """
        super().__init__(name)
        self.params: FlatParams = {}
        for pname, default in defaults.items():
            try:
                param = self.declare_parameter(pname, default, _descriptor(default))
            except ParameterException as err:
                raise ParameterError(name, pname, str(err)) from None
            self.params[pname] = _plain(param.value)
        check_node(name, self.params)
        self.exit_code: int | None = None
        self.rejected_tables = 0
        self._stats_pub = self.create_publisher(String, STATS_TOPIC, qos_profile(RELIABLE_QOS))
        self._stats_due = time.monotonic() + STATS_PERIOD_S
        self._match_report = MatchReport(self)
        self._match_check_due = 0.0

    def apply_scheduling(self) -> None:
        """Put the whole process under the ``scheduling`` policy and on the ``cpu_affinity``
        CPUs of its parameters (where it has them).

        :func:`run_node` calls it: the process is the node's own then. A node created inside
        another program (a test, a benchmark) leaves that program's scheduling alone.
        """
        policy = self.params.get("scheduling")
        if isinstance(policy, str) and policy != "normal":
            if apply_process_scheduling(policy):
                self.get_logger().info(f"scheduling: {policy} (all threads of the process)")
            else:
                self.get_logger().warn(f"scheduling {policy!r} is not supported here: left normal")
        affinity = self.params.get("cpu_affinity")
        if isinstance(affinity, str) and affinity != "any":
            cpus = apply_process_affinity(affinity)
            if cpus is None:
                self.get_logger().warn(f"cpu_affinity {affinity!r} is not supported here: left any")
            else:
                listed = ",".join(str(c) for c in sorted(cpus))
                self.get_logger().info(f"cpu_affinity: {affinity}, CPUs {listed}")

    def reject(self, why: str) -> None:
        """Drop a message that is not what its topic carries: counted in ``rejected_tables``,
        warned at most every 10 s."""
        self.rejected_tables += 1
        self.get_logger().warn(why, throttle_duration_sec=10.0)

    def subscribe(
        self,
        msg_type: type[MsgT],
        topic: str,
        callback: Callable[[MsgT], None],
        spec: QosSpec | None = None,
    ) -> Subscription:
        """Subscribe with the contract's QoS (or ``spec`` for a topic outside the contract)."""
        subscription = self.create_subscription(msg_type, topic, callback, qos_for(topic, spec))
        if topic in TOPICS_BY_NAME:
            self._match_report.readers[topic] = subscription
        return subscription

    def publisher(self, msg_type: type[Any], topic: str, spec: QosSpec | None = None) -> Publisher:
        """A publisher with the contract's QoS."""
        return self.create_publisher(msg_type, topic, qos_for(topic, spec, role="writer"))

    def number(self, name: str) -> float:
        """A numeric parameter of this node."""
        return number(self.params, name, self.get_name())

    def integer(self, name: str) -> int:
        """An integer parameter of this node."""
        return integer(self.params, name, self.get_name())

    def poll(self) -> None:
        """The node's work on what the callbacks stored (called after each of them, and at least
        every :meth:`poll_timeout_s`)."""

    def poll_timeout_s(self) -> float:
        """How long the loop may wait for a message before calling :meth:`poll` anyway."""
        return POLL_PERIOD_S

    def shutdown(self) -> None:
        """Last words before the node is destroyed (e.g. a zero ``/cmd_vel``)."""

    def statistics(self) -> dict[str, Any]:
        """Compute times and counters, written to the ``stats_file`` parameter's path."""
        return {}

    def publish_statistics_if_due(self) -> None:
        """The live summary of the statistics, once per :data:`STATS_PERIOD_S`."""
        now = time.monotonic()
        if now < self._stats_due:
            return
        self._stats_due = now + STATS_PERIOD_S
        summary = live_statistics(self.get_name(), self.statistics())
        self._stats_pub.publish(String(data=json.dumps(summary)))

    def report_matches_if_due(self) -> None:
        """The node's :class:`MatchReport`, if it changed (looked at every
        :data:`MATCH_CHECK_PERIOD_S`)."""
        now = time.monotonic()
        if now < self._match_check_due:
            return
        self._match_check_due = now + MATCH_CHECK_PERIOD_S
        self._match_report.publish_if_changed()

    def write_statistics(self) -> None:
        path = self.params.get("stats_file")
        if isinstance(path, str) and path:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(json.dumps({"node": self.get_name(), **self.statistics()}))


def run_node(factory: Callable[[], GraphNode], argv: list[str] | None = None) -> int:
    """Initialise rclpy, create the node and spin it until a signal or its ``exit_code``.

    Args:
        factory: creates the node (after ``rclpy.init``).
        argv: the process arguments (default ``sys.argv``), ``--ros-args`` included.

    Returns:
        The process exit code.
    """
    stop = StopFlag()
    stop.install()
    rclpy.init(
        args=sys.argv if argv is None else argv, signal_handler_options=SignalHandlerOptions.NO
    )
    node: GraphNode | None = None
    executor = EventsExecutor()
    try:
        try:
            node = factory()
        except ParameterError as err:
            print(f"error: {err}", file=sys.stderr)
            return EXIT_BAD_CONFIG
        node.apply_scheduling()
        executor.add_node(node)
        while not stop.is_set and node.exit_code is None:
            # One callback (or none, at the time-out) per turn: the executor hands events over
            # in the order they arrived, so poll() has seen everything that came before this
            # one. Draining with spin_once(0) until nothing is left cost ~90 us per idle call,
            # on the scan -> /cmd_vel path of every hop.
            executor.spin_once(timeout_sec=node.poll_timeout_s())
            node.poll()
            node.publish_statistics_if_due()
            node.report_matches_if_due()
        return EXIT_OK if node.exit_code is None else node.exit_code
    finally:
        if node is not None:
            node.shutdown()
            node.write_statistics()
            # Let reliable last messages (a zero /cmd_vel) leave before the participant goes.
            deadline = time.monotonic() + 0.2
            while time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.02)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
