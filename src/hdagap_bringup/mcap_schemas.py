"""Message definitions for MCAP schemas, the way rosbag2 writes them (pure, no rclpy).

An MCAP schema with encoding ``ros2msg`` carries the *complete* definition of a type: its own
``.msg`` text first, then every type it depends on, recursively, each after an 80-``=`` line and a
``MSG: pkg/Name`` line. :func:`ros2msg_definition` builds that text exactly as rosbag2's
``LocalMessageDefinitionSource`` does (depth first, dependencies of one file in sorted order, each
type once), reading the ``.msg`` files the ROS wheels install under ``<prefix>/share/<pkg>/msg``.

``tf2_msgs`` has no wheel, so the definition of ``tf2_msgs/msg/TFMessage`` is embedded here and
:func:`encode_tf_message` serialises it with mcap-ros2-support's dynamic CDR encoder.
"""

from __future__ import annotations

import os
import re
import struct
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from mcap_ros2._dynamic import EncoderFunction, serialize_dynamic

from hdagap_msgs_py.topics import FRAME_BASE_LINK, FRAME_BASE_SCAN, FRAME_MAP, FRAME_ODOM

DELIMITER = "=" * 80
"""The line between two definitions of a ``ros2msg`` schema."""

TF_MESSAGE_TYPE = "tf2_msgs/msg/TFMessage"
TF_MESSAGE_DEFINITION = "geometry_msgs/TransformStamped[] transforms\n"
"""``tf2_msgs/msg/TFMessage.msg`` as the tf2_msgs package ships it (one field)."""

# rosbag2's list, plus wstring (which rosbag2 would look for as a message and fall back to IDL).
PRIMITIVE_TYPES = frozenset(
    {
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
        "int32", "uint32", "int64", "uint64", "string", "wstring",
    }
)  # fmt: skip

STAMP_TYPES = frozenset({"std_msgs/Header", "builtin_interfaces/Time"})
"""Field types that put a ``builtin_interfaces/Time`` at the very start of the CDR payload."""

# A field line starts with its type ("geometry_msgs/Pose[] poses", "float64[36] covariance");
# comment lines start with '#', so they never match. Same pattern as rosbag2's.
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_TYPE_NAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:msg/)?([a-zA-Z][a-zA-Z0-9_]*)$")

_CDR_BE, _CDR_LE = 0x00, 0x01


class MessageDefinitionNotFoundError(LookupError):
    """No ``.msg`` file for a type in any share directory."""


@dataclass(frozen=True)
class Transform:
    """One ``geometry_msgs/TransformStamped``: parent -> child at a stamp.

    Attributes:
        stamp_ns: stamp, nanoseconds (sim or wall time, as the source message).
        parent: ``header.frame_id``.
        child: ``child_frame_id``.
        translation: x, y, z in metres.
        rotation: quaternion x, y, z, w.
    """

    stamp_ns: int
    parent: str
    child: str
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


def split_type_name(type_name: str) -> tuple[str, str]:
    """Split ``pkg/msg/Name`` or ``pkg/Name`` into ``(pkg, Name)``.

    Raises:
        ValueError: the name has neither form (services and actions are not messages).
    """
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise ValueError(f"not a message type name (pkg/msg/Name): {type_name!r}")
    return match.group(1), match.group(2)


def share_directories() -> tuple[Path, ...]:
    """Where ``<pkg>/msg/<Name>.msg`` files are looked for, in order.

    The prefixes of ``AMENT_PREFIX_PATH`` (a sourced ROS install) first, then this interpreter's
    prefix, where the ``ros-jazzy-*`` wheels install their share directories.
    """
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return tuple(dict.fromkeys(Path(p) / "share" for p in prefixes))


@cache
def msg_file_text(type_name: str) -> str:
    """The text of a type's ``.msg`` file, unchanged.

    Raises:
        MessageDefinitionNotFoundError: no share directory has the file.
    """
    package, name = split_type_name(type_name)
    searched = [d / package / "msg" / f"{name}.msg" for d in share_directories()]
    for path in searched:
        if path.is_file():
            return path.read_text()
    raise MessageDefinitionNotFoundError(
        f"no definition for {type_name}: none of {', '.join(map(str, searched))} exists "
        f"(is the ros-jazzy-{package.replace('_', '-')} wheel installed?)"
    )


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a ``.msg`` text as ``pkg/Name``, sorted, each once.

    Args:
        text: ``.msg`` file content.
        package: the file's own package, for field types written without one.
    """
    found = set()
    for field_type in _FIELD_TYPE.findall(text):
        if field_type in PRIMITIVE_TYPES:
            continue
        found.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(found)


def ros2msg_definition(type_name: str, root_text: str | None = None) -> str:
    """The complete ``ros2msg`` definition of a type, as rosbag2 stores it in an MCAP schema.

    Args:
        type_name: ``pkg/msg/Name``.
        root_text: the type's own ``.msg`` text when it is not installed (``TFMessage``); its
            dependencies are still read from the share directories.

    Raises:
        MessageDefinitionNotFoundError: the type or one of its dependencies is not installed.
    """
    package, _ = split_type_name(type_name)
    seen: set[str] = set()

    def with_dependencies(text: str, text_package: str) -> str:
        parts = [text]
        for dependency in msg_dependencies(text, text_package):
            if dependency in seen:
                continue
            seen.add(dependency)
            parts.append(f"\n{DELIMITER}\nMSG: {dependency}\n")
            parts.append(with_dependencies(msg_file_text(dependency), dependency.split("/")[0]))
        return "".join(parts)

    return with_dependencies(
        root_text if root_text is not None else msg_file_text(type_name), package
    )


def starts_with_stamp(type_name: str, root_text: str | None = None) -> bool:
    """Whether a type's first field is a ``Header`` or a ``Time`` (its CDR begins with a stamp).

    True for every stamped message and for ``rosgraph_msgs/msg/Clock``; the recorder then takes
    the MCAP ``publish_time`` from the payload with :func:`leading_stamp_ns`.
    """
    package, _ = split_type_name(type_name)
    text = root_text if root_text is not None else msg_file_text(type_name)
    first = _FIELD_TYPE.search(text)
    if first is None:
        return False
    field_type = first.group(1)
    return (field_type if "/" in field_type else f"{package}/{field_type}") in STAMP_TYPES


def leading_stamp_ns(cdr: bytes) -> int:
    """The ``builtin_interfaces/Time`` at the start of a CDR payload, in nanoseconds.

    Only meaningful for types where :func:`starts_with_stamp` holds: after the 4-byte
    encapsulation header come ``int32 sec`` and ``uint32 nanosec``.

    Raises:
        ValueError: the payload is too short or its encapsulation is not plain CDR.
    """
    if len(cdr) < 12 or cdr[0] != 0 or cdr[1] not in (_CDR_BE, _CDR_LE):
        raise ValueError(f"not a CDR payload starting with a stamp ({len(cdr)} bytes)")
    sec, nanosec = struct.unpack_from("<iI" if cdr[1] == _CDR_LE else ">iI", cdr, 4)
    return int(sec) * 1_000_000_000 + int(nanosec)


def odometry_transforms(
    stamp_ns: int,
    position: tuple[float, float, float],
    orientation: tuple[float, float, float, float],
    odom_frame: str = "",
    base_frame: str = "",
) -> tuple[Transform, Transform, Transform]:
    """The transform tree of one odometry message: map -> odom -> base_link -> base_scan.

    ``map -> odom`` and ``base_link -> base_scan`` are identities (the simulator's odometry is
    its ground truth and the lidar sits at the robot's centre); ``odom -> base_link`` is the pose.

    Args:
        stamp_ns: the odometry stamp, nanoseconds; all three transforms carry it.
        position: the odometry pose position x, y, z, metres.
        orientation: the odometry pose quaternion x, y, z, w.
        odom_frame: the odometry ``header.frame_id``; empty means ``odom``.
        base_frame: the odometry ``child_frame_id``; empty means ``base_link``.
    """
    odom = odom_frame or FRAME_ODOM
    base = base_frame or FRAME_BASE_LINK
    return (
        Transform(stamp_ns, FRAME_MAP, odom),
        Transform(stamp_ns, odom, base, position, orientation),
        Transform(stamp_ns, base, FRAME_BASE_SCAN),
    )


@cache
def tf_message_definition() -> str:
    """The complete ``ros2msg`` definition of ``tf2_msgs/msg/TFMessage``."""
    return ros2msg_definition(TF_MESSAGE_TYPE, TF_MESSAGE_DEFINITION)


@cache
def _tf_encoder() -> EncoderFunction:
    return serialize_dynamic(TF_MESSAGE_TYPE, tf_message_definition())[TF_MESSAGE_TYPE]


def encode_tf_message(transforms: Sequence[Transform]) -> bytes:
    """CDR bytes of a ``tf2_msgs/msg/TFMessage`` holding ``transforms``."""
    return _tf_encoder()(
        {
            "transforms": [
                {
                    "header": {
                        "stamp": {
                            "sec": t.stamp_ns // 1_000_000_000,
                            "nanosec": t.stamp_ns % 1_000_000_000,
                        },
                        "frame_id": t.parent,
                    },
                    "child_frame_id": t.child,
                    "transform": {
                        "translation": dict(zip("xyz", t.translation, strict=True)),
                        "rotation": dict(zip("xyzw", t.rotation, strict=True)),
                    },
                }
                for t in transforms
            ]
        }
    )
