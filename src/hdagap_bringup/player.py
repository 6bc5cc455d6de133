"""Replay an MCAP recording: the recorded bytes, on their topics, with their timing.

``python -m hdagap_bringup.player RUN.mcap [--rate F] [--topics a,b,...] [--no-clock]
[--clock-hz HZ] [--wait-for-subscribers S] [--ros-args ...]``

Messages go out in log-time order, ``(log_time - first log_time) / rate`` after the start, as the
serialised bytes that were recorded (``Publisher.publish(bytes)``), each topic with its QoS from
:mod:`hdagap_msgs_py.topics` (topics outside the contract: reliable, depth 10). With
``publish_clock`` the player is the clock of the graph: it publishes ``/clock`` from the
recording's timeline (the log time of each message before it goes out, and every
``1 / clock_hz`` wall seconds in between) and does not replay the recorded ``/clock``. Topics whose
type is not installed (``/tf``: there is no tf2_msgs wheel) are skipped with one warning each.
A recording whose recorder was killed plays up to its last complete chunk.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

import rclpy
from builtin_interfaces.msg import Time
from mcap.exceptions import McapError
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from hdagap_bringup.mcap_io import Recording
from hdagap_bringup.ros_types import MessageTypeNotInstalledError, message_class, qos_profile
from hdagap_msgs_py.topics import CLOCK, RELIABLE_QOS, TOPICS_BY_NAME

CLOCK_HZ = 100.0
"""Default rate of the ``/clock`` ticks between messages, per wall second."""

ACK_TIMEOUT_S = 2.0
"""How long the player waits at the end for reliable subscribers to acknowledge everything."""

STOP_POLL_S = 0.02
"""Period of the ``stop`` checks: the callback runs at most this often (and sleeps no longer)."""

_NS_PER_S = 1_000_000_000


@dataclass
class PlaybackReport:
    """What a playback did.

    Attributes:
        published: topic -> messages republished.
        skipped: topic -> why it was not played (type not installed, replaced by the clock).
        clock_messages: ``/clock`` messages the player generated.
        recording_s: span of the played messages' log times, seconds.
        wall_s: wall time of the playback, seconds.
        complete: whether the recording was closed properly (else played up to the kill).
    """

    published: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    clock_messages: int = 0
    recording_s: float = 0.0
    wall_s: float = 0.0
    complete: bool = True


def wall_offset_s(log_time_ns: int, start_log_time_ns: int, rate: float) -> float:
    """When a message is due, in wall seconds after the playback started."""
    return (log_time_ns - start_log_time_ns) / _NS_PER_S / rate


def clock_message(time_ns: int) -> Clock:
    """A ``rosgraph_msgs/Clock`` at ``time_ns`` nanoseconds."""
    return Clock(clock=Time(sec=time_ns // _NS_PER_S, nanosec=time_ns % _NS_PER_S))


class _Playback:
    """The publishers of one playback, its clock and its timeline."""

    def __init__(
        self,
        node: Node,
        rate: float,
        publish_clock: bool,
        clock_hz: float,
        stop: Callable[[], bool],
    ) -> None:
        self.node = node
        self.report = PlaybackReport()
        self.publishers: dict[str, Publisher] = {}
        self._rate = rate
        self._stop = stop
        self._stop_checked_at = -math.inf
        self._stop_requested = False
        self._clock = (
            node.create_publisher(Clock, CLOCK, qos_profile(RELIABLE_QOS))
            if publish_clock
            else None
        )
        self._sleep_slice_s = min(STOP_POLL_S, 1.0 / clock_hz) if publish_clock else STOP_POLL_S
        self._clock_ns = -1

    def add_topic(self, topic: str, type_name: str) -> None:
        """Create the topic's publisher, or note why it cannot be played."""
        try:
            cls = message_class(type_name)
        except (MessageTypeNotInstalledError, ValueError) as err:
            self.report.skipped[topic] = str(err)
            self.node.get_logger().warning(f"skipping {topic}: {err}")
            return
        spec = TOPICS_BY_NAME.get(topic)
        qos = qos_profile(spec.qos if spec is not None else RELIABLE_QOS, role="writer")
        self.publishers[topic] = self.node.create_publisher(cls, topic, qos)
        self.report.published[topic] = 0

    def wait_for_subscribers(self, timeout_s: float) -> None:
        """Wait until every publisher (``/clock`` too) has a subscriber, at most ``timeout_s``."""
        everyone = [*self.publishers.values(), *([self._clock] if self._clock else [])]
        deadline = time.monotonic() + timeout_s
        while not self._stopped() and time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in everyone):
                return
            time.sleep(0.02)

    def run(self, recording: Recording) -> None:
        """Publish the recording's messages of the played topics at their times."""
        start_wall = time.monotonic()
        first_ns: int | None = None
        last_ns = 0
        for message in recording.messages(topics=list(self.publishers)):
            if first_ns is None:
                first_ns = message.log_time_ns
            self._sleep_until(start_wall, first_ns, message.log_time_ns)
            if self._stopped():
                break
            last_ns = max(last_ns, message.log_time_ns)
            self._publish_clock(message.log_time_ns)
            self.publishers[message.topic].publish(message.data)
            self.report.published[message.topic] += 1
        self.report.wall_s = time.monotonic() - start_wall
        self.report.recording_s = 0.0 if first_ns is None else (last_ns - first_ns) / _NS_PER_S

    def wait_for_acks(self, timeout_s: float) -> None:
        """Give reliable subscribers the time to receive the last messages."""
        for publisher in self.publishers.values():
            if publisher.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                publisher.wait_for_all_acked(Duration(seconds=timeout_s))

    def _sleep_until(self, start_wall: float, first_ns: int, due_ns: int) -> None:
        """Sleep until ``due_ns`` on the timeline (or a stop), ticking ``/clock`` on the way.

        The ticks follow the timeline but never pass ``due_ns``: a node never sees a clock ahead
        of a message still to come.
        """
        deadline = start_wall + wall_offset_s(due_ns, first_ns, self._rate)
        while (left := deadline - time.monotonic()) > 0 and not self._stopped():
            time.sleep(min(left, self._sleep_slice_s))
            elapsed_ns = int((time.monotonic() - start_wall) * self._rate * _NS_PER_S)
            self._publish_clock(min(first_ns + elapsed_ns, due_ns))

    def _stopped(self) -> bool:
        """The ``stop`` callback's answer, asked again once per :data:`STOP_POLL_S`."""
        now = time.monotonic()
        if now - self._stop_checked_at >= STOP_POLL_S:
            self._stop_checked_at = now
            self._stop_requested = self._stop()
        return self._stop_requested

    def _publish_clock(self, time_ns: int) -> None:
        """Publish ``/clock`` at ``time_ns`` if it advances the clock (and there is one)."""
        if self._clock is None or time_ns <= self._clock_ns:
            return
        self._clock.publish(clock_message(time_ns))
        self._clock_ns = time_ns
        self.report.clock_messages += 1


def play(
    path: Path | str,
    *,
    rate: float = 1.0,
    topics: Iterable[str] | None = None,
    publish_clock: bool = True,
    clock_hz: float = CLOCK_HZ,
    wait_for_subscribers_s: float = 0.0,
    stop: Callable[[], bool] = lambda: False,
    ros_args: Sequence[str] | None = None,
) -> PlaybackReport:
    """Republish a recording on its topics with its timing.

    Runs in its own rclpy context (initialised and shut down here, without signal handlers), so
    it can be called from a process that uses rclpy otherwise.

    Args:
        path: the ``.mcap`` file.
        rate: playback speed factor (2.0 = twice as fast as recorded).
        topics: topics to play (default: all of the recording).
        publish_clock: publish ``/clock`` from the recording's timeline instead of the recorded
            ``/clock``.
        clock_hz: ``/clock`` ticks per wall second between messages.
        wait_for_subscribers_s: before starting, wait up to this long for every publisher to
            have a subscriber (discovery takes a moment; early messages would be lost).
        stop: called about every 20 ms (:data:`STOP_POLL_S`) while playing; playback ends when
            it returns True.
        ros_args: arguments for rclpy (e.g. ``["--ros-args", "-r", "/scan:=/robot/scan"]``).

    Returns:
        What was published and what was skipped.

    Raises:
        ValueError: a non-positive rate or clock rate, or a requested topic not in the recording.
        McapError: the file is not MCAP.
    """
    if not rate > 0 or not clock_hz > 0:
        raise ValueError(f"rate ({rate}) and clock_hz ({clock_hz}) must be positive")
    recording = Recording(Path(path))
    selected = list(recording.topics) if topics is None else list(dict.fromkeys(topics))
    missing = [t for t in selected if t not in recording.topics]
    if missing:
        raise ValueError(
            f"topic(s) {', '.join(missing)} not in {path}; it has {', '.join(recording.topics)}"
        )

    context = Context()
    rclpy.init(
        args=list(ros_args or []), context=context, signal_handler_options=SignalHandlerOptions.NO
    )
    node = Node("player", context=context)
    try:
        playback = _Playback(node, rate, publish_clock, clock_hz, stop)
        playback.report.complete = recording.complete
        for topic in selected:
            if topic == CLOCK and publish_clock:
                playback.report.skipped[topic] = "replaced by the clock generated from log times"
            else:
                playback.add_topic(topic, recording.topics[topic])
        playback.wait_for_subscribers(wait_for_subscribers_s)
        playback.run(recording)
        playback.wait_for_acks(ACK_TIMEOUT_S)
        return playback.report
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def build_parser() -> argparse.ArgumentParser:
    """The player's command line (ROS arguments after ``--ros-args`` are passed to rclpy)."""
    parser = argparse.ArgumentParser(
        prog="python -m hdagap_bringup.player",
        description="Republish an MCAP recording with its timing (and /clock).",
    )
    parser.add_argument("recording", type=Path, help="MCAP file")
    parser.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1)")
    parser.add_argument("--topics", help="comma-separated topics (default: all recorded)")
    parser.add_argument(
        "--no-clock", action="store_true", help="replay the recorded /clock, publish none"
    )
    parser.add_argument("--clock-hz", type=float, default=CLOCK_HZ, help="/clock ticks per second")
    parser.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds for every topic to have a subscriber before starting",
    )
    return parser


def format_report(report: PlaybackReport) -> str:
    """A few human-readable lines: counts per topic, skipped topics, timing."""
    lines = [f"{topic} {count}" for topic, count in report.published.items()]
    lines += [f"{topic} skipped: {why}" for topic, why in report.skipped.items()]
    lines.append(f"{CLOCK} generated {report.clock_messages}" if report.clock_messages else "")
    lines.append(
        f"played {report.recording_s:.3f} s of recording in {report.wall_s:.3f} s"
        + ("" if report.complete else " (recording not closed: played up to its last chunk)")
    )
    return "\n".join(line for line in lines if line)


def main(argv: Sequence[str] | None = None) -> int:
    """Play a recording until it ends or SIGINT / SIGTERM.

    Args:
        argv: arguments without the program name (default ``sys.argv[1:]``), may include
            ``--ros-args ...``.

    Returns:
        The exit status: 0, or 2 for bad arguments or an unreadable recording.
    """
    full_argv = [sys.argv[0], *(sys.argv[1:] if argv is None else argv)]
    args = build_parser().parse_args(remove_ros_args(full_argv)[1:])
    stopped = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stopped
        stopped = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    topics = (
        None if args.topics is None else [t.strip() for t in args.topics.split(",") if t.strip()]
    )
    try:
        report = play(
            args.recording,
            rate=args.rate,
            topics=topics,
            publish_clock=not args.no_clock,
            clock_hz=args.clock_hz,
            wait_for_subscribers_s=args.wait_for_subscribers,
            stop=lambda: stopped,
            ros_args=full_argv,
        )
    except (ValueError, OSError, McapError) as err:
        print(f"player: error: {err}", file=sys.stderr)
        return 2
    print(format_report(report), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
