"""ROS-facing helpers of the recorder, the player and the nodes: message classes by name, QoS
profiles, the report of matched writers.

The ROS 2 wheels do not ship ``rosidl_runtime_py``; :func:`message_class` does what its
``get_message`` does (import ``pkg.msg``, take ``Name``) with an error that says what to install.
"""

from __future__ import annotations

import importlib
import json
from typing import Any, Literal

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from std_msgs.msg import String

from hdagap_bringup.mcap_schemas import split_type_name
from hdagap_msgs_py.topics import LATCHED_QOS, READERS_MATCHED_TOPIC, QosSpec


class MessageTypeNotInstalledError(LookupError):
    """A message type's Python module is not installed (e.g. ``tf2_msgs``: no wheel exists)."""


def message_class(type_name: str) -> type[Any]:
    """The generated Python class of a ROS message type.

    Args:
        type_name: ``pkg/msg/Name`` (or ``pkg/Name``).

    Raises:
        ValueError: the name is not a message type name.
        MessageTypeNotInstalledError: the package or the type is not installed.
    """
    package, name = split_type_name(type_name)
    try:
        module = importlib.import_module(f"{package}.msg")
    except ModuleNotFoundError as err:
        raise MessageTypeNotInstalledError(
            f"message type {type_name} is not installed: no Python package {package!r}"
        ) from err
    try:
        cls: type[Any] = getattr(module, name)
    except AttributeError as err:
        raise MessageTypeNotInstalledError(
            f"message type {type_name} is not installed: {package}.msg has no {name}"
        ) from err
    return cls


def qos_profile(
    spec: QosSpec,
    *,
    min_depth: int = 0,
    role: Literal["reader", "writer", "recorder"] = "reader",
) -> QoSProfile:
    """An rclpy QoS profile for a topic of the contract.

    Args:
        spec: the topic's reliability, depth and durability.
        min_depth: a floor for the history depth (the recorder buffers more than a node).
        role: who uses it. With ``spec.recorder_history``, writers are transient local with
            that much history and the recorder reads transient local; other readers stay
            volatile (a volatile reader matches a transient-local writer and gets only new
            messages).
    """
    depth = max(spec.depth, min_depth)
    transient = spec.transient_local
    if spec.recorder_history and role != "reader":
        transient = True
        if role == "writer":
            depth = max(depth, spec.recorder_history)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=(
            ReliabilityPolicy.BEST_EFFORT
            if spec.reliability == "best_effort"
            else ReliabilityPolicy.RELIABLE
        ),
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE,
    )


class MatchReport:
    """How many writers a node's readers of contract topics have matched, per topic, published
    latched on :data:`~hdagap_msgs_py.topics.READERS_MATCHED_TOPIC` when that changes.

    Args:
        node: the node whose readers these are (it publishes the report, under its name).

    Attributes:
        readers: the readers reported, by contract topic name.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self.readers: dict[str, Subscription] = {}
        self._last: dict[str, int] | None = None
        self._pub = node.create_publisher(
            String, READERS_MATCHED_TOPIC, qos_profile(LATCHED_QOS, role="writer")
        )

    def publish_if_changed(self) -> None:
        matched = {topic: sub.get_publisher_count() for topic, sub in self.readers.items()}
        if matched != self._last:
            self._last = matched
            report = {"node": self.node.get_name(), "matched": matched}
            self._pub.publish(String(data=json.dumps(report)))
