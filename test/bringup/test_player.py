"""The player: timing helpers, errors, and a replay that republishes every message (issue 3, 8d).

The recording is written in-process with the recorder's writer (serialising needs no rclpy
context); the player and the counting subscriber run as subprocesses on a free ROS_DOMAIN_ID.
"""

from __future__ import annotations

import base64
import json
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan, PointCloud2

from hdagap_bringup.mcap_io import RecordingWriter
from hdagap_bringup.mcap_schemas import (
    TF_MESSAGE_TYPE,
    encode_tf_message,
    odometry_transforms,
    tf_message_definition,
)
from hdagap_bringup.player import PlaybackReport, clock_message, format_report, play, wall_offset_s
from hdagap_bringup.ros_types import MessageTypeNotInstalledError, message_class
from hdagap_msgs_py.topics import TOPICS_BY_NAME

TIMEOUT_S = 30.0
START_NS = 1_000 * 10**9  # the recording's timeline starts at sim time 1000 s
STEP_NS = 50_000_000  # 20 Hz

# Subscribes raw to every topic of the contract, prints "ready", and on SIGINT prints a JSON
# object: topic -> each payload received (base64), in order, and the /clock times, decoded.
COUNTING_SUBSCRIBER = r"""
import base64, json, signal
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from hdagap_bringup.ros_types import message_class, qos_profile
from hdagap_msgs_py.topics import TOPICS

stop = []
signal.signal(signal.SIGINT, lambda *_: stop.append(1))
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("counting_subscriber")
got = {t.name: [] for t in TOPICS}
clock_ns = []

def on_message(topic, data):
    got[topic].append(base64.b64encode(data).decode())
    if topic == "/clock":
        c = deserialize_message(data, Clock).clock
        clock_ns.append(c.sec * 10**9 + c.nanosec)

for spec in TOPICS:
    node.create_subscription(message_class(spec.type_name), spec.name,
                             lambda data, t=spec.name: on_message(t, data),
                             qos_profile(spec.qos, min_depth=1000), raw=True)
executor = EventsExecutor()
executor.add_node(node)
print("ready", flush=True)
while not stop:
    executor.spin_once(timeout_sec=0.05)
print(json.dumps({"got": got, "clock_ns": clock_ns}), flush=True)
"""


def _stamped(message: Any, t_ns: int) -> Any:
    """``message`` with its header stamped at ``t_ns``."""
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(t_ns, 10**9)
    return message


def _write_fixture_recording(path: Path) -> dict[str, list[bytes]]:
    """One second of a graph at 20 Hz (plus a latched goal and /tf); returns what was written."""
    written: dict[str, list[bytes]] = {}
    types = {
        "/clock": "rosgraph_msgs/msg/Clock",
        "/scan": "sensor_msgs/msg/LaserScan",
        "/odom": "nav_msgs/msg/Odometry",
        "/goal_pose": "geometry_msgs/msg/PoseStamped",
        "/cmd_vel": "geometry_msgs/msg/Twist",
        "/hdagap/plan": "nav_msgs/msg/Path",
        "/hdagap/tracks": "sensor_msgs/msg/PointCloud2",
    }
    with RecordingWriter(path) as writer:
        for topic, type_name in types.items():
            writer.add_topic(topic, type_name)
        writer.add_topic("/tf", TF_MESSAGE_TYPE, tf_message_definition())

        def write(topic: str, data: bytes, t_ns: int) -> None:
            writer.write(topic, data, t_ns, t_ns)
            written.setdefault(topic, []).append(data)

        write("/goal_pose", serialize_message(_stamped(PoseStamped(), START_NS)), START_NS)
        for k in range(21):
            t = START_NS + k * STEP_NS
            write("/clock", serialize_message(clock_message(t)), t)
            scan = _stamped(LaserScan(range_max=5.0, ranges=[1.0 + 0.01 * k] * 360), t)
            write("/scan", serialize_message(scan), t)
            odom = _stamped(Odometry(), t)
            odom.pose.pose.position.x = 0.01 * k
            write("/odom", serialize_message(odom), t)
            transforms = odometry_transforms(t, (0.01 * k, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
            write("/tf", encode_tf_message(transforms), t)
            twist = Twist()
            twist.linear.x = 0.1 * k
            write("/cmd_vel", serialize_message(twist), t + STEP_NS // 2)
            if k % 2 == 0:
                write("/hdagap/tracks", serialize_message(_stamped(PointCloud2(), t)), t)
            if k % 5 == 0:
                plan = _stamped(PathMsg(poses=[PoseStamped()] * 3), t)
                write("/hdagap/plan", serialize_message(plan), t)
    return written


# --- pure -----------------------------------------------------------------------------------


def test_timeline_scales_with_rate() -> None:
    assert wall_offset_s(START_NS + 2 * 10**9, START_NS, 1.0) == pytest.approx(2.0)
    assert wall_offset_s(START_NS + 2 * 10**9, START_NS, 4.0) == pytest.approx(0.5)
    clock = clock_message(1_234_567_890_123)
    assert (clock.clock.sec, clock.clock.nanosec) == (1234, 567_890_123)


def test_message_classes_resolve_by_name() -> None:
    assert message_class("sensor_msgs/msg/LaserScan") is LaserScan
    assert message_class("rosgraph_msgs/Clock") is Clock
    with pytest.raises(MessageTypeNotInstalledError, match="tf2_msgs"):
        message_class(TF_MESSAGE_TYPE)
    with pytest.raises(MessageTypeNotInstalledError, match="has no Nope"):
        message_class("geometry_msgs/msg/Nope")


def test_bad_arguments_fail_before_any_ros(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    _write_fixture_recording(path)
    with pytest.raises(ValueError, match="rate"):
        play(path, rate=0.0)
    with pytest.raises(ValueError, match="/nope not in"):
        play(path, topics=["/scan", "/nope"])


def test_report_lists_counts_and_skips() -> None:
    report = PlaybackReport(
        published={"/scan": 3}, skipped={"/tf": "not installed"}, clock_messages=5,
        recording_s=1.0, wall_s=0.5, complete=False,
    )  # fmt: skip
    text = format_report(report)
    assert "/scan 3" in text and "/tf skipped: not installed" in text
    assert "/clock generated 5" in text and "last chunk" in text


# --- replay through DDS (subprocesses) -------------------------------------------------------


def test_replay_republishes_every_message(tmp_path: Path, ros_env: dict[str, str]) -> None:
    recording = tmp_path / "run.mcap"
    written = _write_fixture_recording(recording)
    subscriber = subprocess.Popen(
        [sys.executable, "-c", COUNTING_SUBSCRIBER],
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    try:
        assert subscriber.stdout is not None
        readable, _, _ = select.select([subscriber.stdout], [], [], TIMEOUT_S)
        assert readable and subscriber.stdout.readline().strip() == b"ready"
        rate = 2.0
        player = subprocess.run(
            [sys.executable, "-m", "hdagap_bringup.player", str(recording), "--rate", str(rate),
             "--wait-for-subscribers", "15"],
            env=ros_env,
            capture_output=True,
            timeout=TIMEOUT_S,
            check=False,
        )  # fmt: skip
        assert player.returncode == 0, player.stderr.decode()
        time.sleep(0.3)
    finally:
        subscriber.send_signal(signal.SIGINT)
        out, _ = subscriber.communicate(timeout=10)
    result = json.loads(out.decode().splitlines()[-1])
    report = player.stdout.decode()

    # Every recorded message of an installed type, in order. Compared decoded: DDS may pad a
    # payload to 4 bytes (and say so in the encapsulation options), which changes the bytes.
    for topic, payloads in written.items():
        if topic in ("/tf", "/clock"):
            continue
        cls = message_class(TOPICS_BY_NAME[topic].type_name)
        received = [deserialize_message(base64.b64decode(p), cls) for p in result["got"][topic]]
        assert received == [deserialize_message(p, cls) for p in payloads], topic
        assert f"{topic} {len(payloads)}" in report
    assert "/tf skipped" in report and "tf2_msgs" in report
    # The clock comes from the recording's timeline: it starts and ends with it, never goes back.
    clock = result["clock_ns"]
    assert clock[0] == START_NS and clock[-1] == START_NS + 20 * STEP_NS + STEP_NS // 2
    assert clock == sorted(clock) and len(clock) >= len(written["/clock"])
    # With its timing: 1.025 s of recording at rate 2 takes about half a second.
    played = re.search(r"played ([\d.]+) s of recording in ([\d.]+) s", report)
    assert played is not None
    recording_s, wall_s = map(float, played.groups())
    assert recording_s == pytest.approx(1.025)
    assert recording_s / rate <= wall_s < recording_s / rate + 1.0
