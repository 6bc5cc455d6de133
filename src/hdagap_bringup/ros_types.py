"""ROS-facing helpers of the recorder and the player: message classes by name, QoS profiles.

The ROS 2 wheels do not ship ``rosidl_runtime_py``; :func:`message_class` does what its
``get_message`` does (import ``pkg.msg``, take ``Name``) with an error that says what to install.
"""

from __future__ import annotations

import importlib
from typing import Any, Literal

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from hdagap_bringup.mcap_schemas import split_type_name
from hdagap_msgs_py.topics import QosSpec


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
