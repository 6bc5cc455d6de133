"""The recorder node: every graph topic, as received, into one MCAP file (plus ``/tf``).

``python -m hdagap_bringup.recorder --output RUN.mcap [--topics /scan,/odom,...]
[--chunk-size BYTES] [--flush-interval S] [--compression zstd|lz4]
[--cpu-affinity planning|control|any] [--ros-args ...]``

Subscriptions are raw (the CDR bytes are written untouched) with each topic's reliability and
durability from :mod:`hdagap_msgs_py.topics` and a history depth of at least
:data:`RECORDER_DEPTH`, so a busy moment does not drop messages. Channels are named after the
resolved topic names (remappings applied). ``log_time`` is the receipt time: with the ROS
parameter ``use_sim_time``, the last ``/clock`` received (ROS time; before the first one, the
message's stamp, else 0); wall time otherwise. ``publish_time`` is the message's header stamp
(the clock itself for ``/clock``), or the receipt time for types without one. Each ``/odom``
message also produces a ``/tf`` message (``tf2_msgs/msg/TFMessage``: map -> odom -> base_link ->
base_scan, at the odometry stamp) so that Foxglove can place scans and markers.

How many writers of each topic its readers have matched goes out (latched) on
:data:`~hdagap_msgs_py.topics.READERS_MATCHED_TOPIC`, as every node's does
(:class:`~hdagap_bringup.node_runtime.MatchReport`), whenever that changes, checked every loop
turn of at most :data:`SPIN_TIMEOUT_S`: the simulator waits for it before its first step.

The recorder wakes for every message of every topic. By default it keeps off the control path's
CPU (``--cpu-affinity planning``, as the planner and the uncertainty node; see
:mod:`hdagap_bringup.scheduling`), where it would delay the scan's way to ``/cmd_vel``; it keeps
the normal policy, so the planning nodes at ``idle`` never hold it up.

Durability (see :mod:`hdagap_bringup.mcap_io`): chunks of at most 256 KiB or 1 s; SIGKILL loses
only the open chunk; SIGINT / SIGTERM stop the loop, close the file with its summary and indexes,
and lose nothing. Exit status: 0 after a clean close, 2 for bad arguments or an unwritable output.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from types import FrameType

import rclpy
from nav_msgs.msg import Odometry
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from hdagap_bringup.mcap_io import CHUNK_SIZE_BYTES, FLUSH_INTERVAL_S, RecordingWriter
from hdagap_bringup.mcap_schemas import (
    TF_MESSAGE_TYPE,
    encode_tf_message,
    leading_stamp_ns,
    odometry_transforms,
    starts_with_stamp,
    tf_message_definition,
)
from hdagap_bringup.ros_types import MatchReport, message_class, qos_profile
from hdagap_bringup.scheduling import CPU_AFFINITIES, apply_process_affinity
from hdagap_msgs_py.topics import (
    CLOCK,
    ODOM,
    TF,
    TOPICS,
    TOPICS_BY_NAME,
    TopicSpec,
)

RECORDER_DEPTH = 100
"""Minimum history depth of the recorder's subscriptions."""

SPIN_TIMEOUT_S = 0.1
"""Longest wait of one loop turn: bounds the reaction to a stop signal and to a due flush."""

EXIT_BAD_ARGS = 2


class RecorderNode(Node):
    """Subscribes raw to the given topics and appends every message to ``writer``.

    Args:
        writer: the open recording; the node registers its topics in it.
        topics: what to record. With :data:`~hdagap_msgs_py.topics.ODOM` among them, ``/tf`` is
            written too.
    """

    def __init__(self, writer: RecordingWriter, topics: Sequence[TopicSpec]) -> None:
        super().__init__("recorder")
        self._writer = writer
        self._tf_topic = self.resolve_topic_name(TF)
        # Node.get_clock().now() costs as much as writing the message; the receipt time is
        # either the wall clock or, in sim time, the last /clock received (what ROS time is).
        self._use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self._sim_time_ns = 0
        self._match_report = MatchReport(self)
        for spec in topics:
            channel = self.resolve_topic_name(spec.name)  # with remappings applied
            writer.add_topic(channel, spec.type_name)
            self._match_report.readers[spec.name] = self.create_subscription(
                message_class(spec.type_name),
                spec.name,
                partial(self._on_message, channel, spec, starts_with_stamp(spec.type_name)),
                qos_profile(spec.qos, min_depth=RECORDER_DEPTH, role="recorder"),
                raw=True,
            )
            if spec.name == ODOM:
                writer.add_topic(self._tf_topic, TF_MESSAGE_TYPE, tf_message_definition())
        if self._use_sim_time and CLOCK not in {spec.name for spec in topics}:
            self.create_subscription(
                Clock, CLOCK, self._on_clock, qos_profile(TOPICS_BY_NAME[CLOCK].qos), raw=True
            )

    def report_matches(self) -> None:
        """Publish how many writers each topic's reader has matched, if that changed."""
        self._match_report.publish_if_changed()

    def _on_clock(self, data: bytes) -> None:
        self._sim_time_ns = leading_stamp_ns(data)

    def _on_message(self, channel: str, spec: TopicSpec, stamped: bool, data: bytes) -> None:
        if spec.name == CLOCK:
            self._on_clock(data)
        log_time_ns = self._sim_time_ns if self._use_sim_time else time.time_ns()
        publish_time_ns = leading_stamp_ns(data) if stamped else log_time_ns
        if log_time_ns == 0:  # sim time before the first /clock: the stamp is the best guess
            log_time_ns = publish_time_ns
        self._writer.write(channel, data, log_time_ns, publish_time_ns)
        if spec.name == ODOM:
            self._write_tf(data, log_time_ns, publish_time_ns)

    def _write_tf(self, odom_cdr: bytes, log_time_ns: int, stamp_ns: int) -> None:
        odom = deserialize_message(odom_cdr, Odometry)
        p, q = odom.pose.pose.position, odom.pose.pose.orientation
        transforms = odometry_transforms(
            stamp_ns,
            (p.x, p.y, p.z),
            (q.x, q.y, q.z, q.w),
            odom_frame=odom.header.frame_id,
            base_frame=odom.child_frame_id,
        )
        self._writer.write(self._tf_topic, encode_tf_message(transforms), log_time_ns, stamp_ns)


def select_topics(names: str | None) -> tuple[TopicSpec, ...]:
    """The topics to record from a comma-separated list; ``None`` means all of the contract.

    Raises:
        ValueError: a name is not a topic of :data:`~hdagap_msgs_py.topics.TOPICS`.
    """
    if names is None:
        return TOPICS
    wanted = [n.strip() for n in names.split(",") if n.strip()]
    unknown = [n for n in wanted if n not in TOPICS_BY_NAME]
    if unknown or not wanted:
        raise ValueError(
            f"unknown topic(s) {', '.join(unknown) or '(none given)'}; "
            f"known: {', '.join(TOPICS_BY_NAME)}"
        )
    return tuple(TOPICS_BY_NAME[n] for n in dict.fromkeys(wanted))


def build_parser() -> argparse.ArgumentParser:
    """The recorder's command line (ROS arguments after ``--ros-args`` are passed to rclpy)."""
    parser = argparse.ArgumentParser(
        prog="python -m hdagap_bringup.recorder",
        description="Record the graph's topics (and /tf from /odom) to an MCAP file.",
    )
    parser.add_argument("--output", "-o", type=Path, required=True, help="MCAP file to write")
    parser.add_argument(
        "--topics", help=f"comma-separated topics (default: all of {', '.join(TOPICS_BY_NAME)})"
    )
    parser.add_argument(
        "--chunk-size",
        type=int,
        default=CHUNK_SIZE_BYTES,
        help="close a chunk past this many uncompressed bytes (default %(default)s)",
    )
    parser.add_argument(
        "--flush-interval",
        type=float,
        default=FLUSH_INTERVAL_S,
        help="close a chunk this many seconds after its first message (default %(default)s)",
    )
    parser.add_argument("--compression", choices=("zstd", "lz4"), default="zstd")
    parser.add_argument(
        "--cpu-affinity",
        choices=CPU_AFFINITIES,
        default="planning",
        help="CPUs to run on, as a node's cpu_affinity parameter (default %(default)s)",
    )
    return parser


class _StopFlag:
    """Set by SIGINT / SIGTERM; the spin loop checks it."""

    def __init__(self) -> None:
        self.is_set = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.is_set = True


def main(argv: Sequence[str] | None = None) -> int:
    """Run the recorder until SIGINT or SIGTERM.

    Args:
        argv: arguments without the program name (default ``sys.argv[1:]``), may include
            ``--ros-args ...``.

    Returns:
        The exit status.
    """
    full_argv = [sys.argv[0], *(sys.argv[1:] if argv is None else argv)]
    parser = build_parser()
    args = parser.parse_args(remove_ros_args(full_argv)[1:])
    try:
        topics = select_topics(args.topics)
        writer = RecordingWriter(
            args.output,
            chunk_size_bytes=args.chunk_size,
            flush_interval_s=args.flush_interval,
            compression=args.compression,
        )
    except (ValueError, OSError) as err:
        print(f"recorder: error: {err}", file=sys.stderr)
        return EXIT_BAD_ARGS

    # Before rclpy starts its threads: they inherit it.
    apply_process_affinity(args.cpu_affinity)
    stop = _StopFlag()
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    rclpy.init(args=full_argv, signal_handler_options=SignalHandlerOptions.NO)
    executor = EventsExecutor()
    try:
        node = RecorderNode(writer, topics)
        executor.add_node(node)
        node.get_logger().info(
            f"recording {len(writer.message_counts)} topics to {args.output} "
            f"(chunks <= {args.chunk_size} B or {args.flush_interval} s, {args.compression})"
        )
        next_report = 0.0
        while not stop.is_set:
            executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
            writer.flush_if_due()
            if time.monotonic() >= next_report:
                node.report_matches()
                next_report = time.monotonic() + SPIN_TIMEOUT_S
        node.get_logger().info(
            f"closing {args.output}: "
            + ", ".join(f"{t} {n}" for t, n in writer.message_counts.items())
        )
    finally:
        writer.close()
        executor.shutdown()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
