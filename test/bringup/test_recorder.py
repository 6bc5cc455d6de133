"""The recorder: rosbag2-style schemas, the MCAP writer, and the node against a fixture publisher.

Pure parts run in-process (serialising messages needs no rclpy context). Everything that uses
DDS runs in subprocesses, each test on its own free ROS_DOMAIN_ID, with bounded timeouts.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import signal
import struct
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from geometry_msgs.msg import Twist
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap_ros2.reader import read_ros2_messages
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from hdagap_bringup.cli import main
from hdagap_bringup.mcap_io import Recording, RecordingWriter, recover
from hdagap_bringup.mcap_schemas import (
    DELIMITER,
    TF_MESSAGE_TYPE,
    MessageDefinitionNotFoundError,
    Transform,
    encode_tf_message,
    leading_stamp_ns,
    msg_file_text,
    odometry_transforms,
    ros2msg_definition,
    starts_with_stamp,
    tf_message_definition,
)
from hdagap_bringup.recorder import select_topics
from hdagap_bringup.scheduling import affinity_cpus, thread_affinities
from hdagap_msgs_py.codecs import encode_markers
from hdagap_msgs_py.markers import MarkerBoard, goal_marker
from hdagap_msgs_py.topics import TOPICS

TIMEOUT_S = 35.0

# Publishes N messages per topic (Clock, LaserScan, Odometry, Path, Twist, PointCloud2, or a
# subset) once every publisher has matched a subscriber, waits for the acknowledgements, prints a
# JSON line with what it sent. Step i: /clock and stamps at 100 s + i * 0.1 s, odometry x = 0.1 i.
FIXTURE_PUBLISHER = r"""
import json, math, sys, time
import rclpy
from rclpy.duration import Duration
from rclpy.signals import SignalHandlerOptions
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry, Path
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan, PointCloud2, PointField
from hdagap_bringup.ros_types import qos_profile
from hdagap_msgs_py.topics import TOPICS_BY_NAME

n, period, topics = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3].split(",")

def messages(i):
    stamp = Time(sec=100 + i // 10, nanosec=(i % 10) * 100_000_000)
    scan = LaserScan(angle_min=-math.pi, angle_max=math.pi, angle_increment=2 * math.pi / 360,
                     range_min=0.05, range_max=10.0, ranges=[0.5 + i % 7] * 359 + [math.inf])
    scan.header.stamp, scan.header.frame_id = stamp, "base_scan"
    odom = Odometry(child_frame_id="base_link")
    odom.header.stamp, odom.header.frame_id = stamp, "odom"
    odom.pose.pose.position.x = 0.1 * i
    odom.pose.pose.orientation.z = math.sin(0.05 * i)
    odom.pose.pose.orientation.w = math.cos(0.05 * i)
    path = Path(poses=[PoseStamped() for _ in range(5)])
    path.header.stamp, path.header.frame_id = stamp, "odom"
    twist = Twist()
    twist.linear.x = float(i)
    fields = [PointField(name=f, offset=4 * k, datatype=PointField.FLOAT32, count=1)
              for k, f in enumerate("xyz")]
    cloud = PointCloud2(height=1, width=3, point_step=12, row_step=36, data=bytes(range(36)),
                        fields=fields)
    cloud.header.stamp, cloud.header.frame_id = stamp, "odom"
    return {"/clock": Clock(clock=stamp), "/scan": scan, "/odom": odom, "/hdagap/plan": path,
            "/cmd_vel": twist, "/hdagap/tracks": cloud}

rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("fixture_publisher")
classes = {t: type(m) for t, m in messages(0).items()}
pubs = {
    t: node.create_publisher(classes[t], t, qos_profile(TOPICS_BY_NAME[t].qos, role="writer"))
    for t in topics
}
deadline = time.monotonic() + 15
while any(p.get_subscription_count() == 0 for p in pubs.values()):
    if time.monotonic() > deadline:
        sys.exit("fixture publisher: the recorder never matched")
    time.sleep(0.05)
time.sleep(0.2)  # matched on our side; give the recorder's side a moment too
for i in range(n):
    for topic, message in messages(i).items():
        if topic in pubs:
            pubs[topic].publish(message)
    time.sleep(period)
for p in pubs.values():
    p.wait_for_all_acked(Duration(seconds=5))
print(json.dumps({t: n for t in topics}), flush=True)
node.destroy_node()
rclpy.shutdown()
"""

# Follows the recorder's reports on /hdagap/readers_matched while it creates writers on
# /hdagap/tracks and /cmd_vel, then destroys the tracks writer; prints each report it waited for.
MATCH_FOLLOWER = r"""
import json, sys, time
import rclpy
from rclpy.signals import SignalHandlerOptions
from geometry_msgs.msg import Twist
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from hdagap_bringup.ros_types import qos_profile
from hdagap_msgs_py.topics import LATCHED_QOS, READERS_MATCHED_TOPIC, TOPICS_BY_NAME

rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("match_follower")
reports = []
def on_report(m):
    report = json.loads(m.data)
    if report["node"] == "recorder":
        reports.append(report["matched"])

node.create_subscription(String, READERS_MATCHED_TOPIC, on_report, qos_profile(LATCHED_QOS))

def wait_for(wanted):
    deadline = time.monotonic() + 20
    while not reports or any(reports[-1].get(t) != n for t, n in wanted.items()):
        if time.monotonic() > deadline:
            sys.exit(f"no report with {wanted}; last {reports[-1:]}")
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps(reports[-1]), flush=True)

wait_for({"/hdagap/tracks": 0, "/cmd_vel": 0})
def writer(cls, topic):
    return node.create_publisher(cls, topic, qos_profile(TOPICS_BY_NAME[topic].qos, role="writer"))

tracks = writer(PointCloud2, "/hdagap/tracks")
cmd = writer(Twist, "/cmd_vel")
wait_for({"/hdagap/tracks": 1, "/cmd_vel": 1})
node.destroy_publisher(tracks)
wait_for({"/hdagap/tracks": 0, "/cmd_vel": 1})
node.destroy_node()
rclpy.shutdown()
"""

FIXTURE_TOPICS = ("/clock", "/scan", "/odom", "/hdagap/plan", "/cmd_vel", "/hdagap/tracks")
STAMPED = {"/scan", "/odom", "/hdagap/plan", "/hdagap/tracks", "/tf"}
STEP_NS = 100_000_000


def _start_recorder(env: dict[str, str], out: Path, *args: str) -> subprocess.Popen[bytes]:
    """Start the recorder; the fixture publisher waits for it to match, so no wait here."""
    with (out.parent / "recorder.log").open("wb") as log:
        return subprocess.Popen(
            [sys.executable, "-m", "hdagap_bringup.recorder", "--output", str(out), *args],
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )


def _publish(env: dict[str, str], n: int, period_s: float, topics: tuple[str, ...]) -> None:
    done = subprocess.run(
        [sys.executable, "-c", FIXTURE_PUBLISHER, str(n), str(period_s), ",".join(topics)],
        env=env,
        capture_output=True,
        timeout=TIMEOUT_S,
        check=False,
    )
    assert done.returncode == 0, done.stderr.decode()
    assert json.loads(done.stdout) == dict.fromkeys(topics, n)


def _stop(process: subprocess.Popen[bytes], sig: signal.Signals) -> int:
    process.send_signal(sig)
    try:
        return process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
        raise


# --- schema text (pure) ---------------------------------------------------------------------


def _sections(definition: str) -> list[tuple[str, str]]:
    """(``MSG:`` name, text) of each dependency section of a ros2msg definition."""
    parts = definition.split(f"\n{DELIMITER}\n")
    out = []
    for part in parts[1:]:
        header, _, text = part.partition("\n")
        assert header.startswith("MSG: ")
        out.append((header.removeprefix("MSG: "), text))
    return out


def test_definition_has_rosbag2_layout() -> None:
    text = ros2msg_definition("nav_msgs/msg/Odometry")
    assert text.startswith(msg_file_text("nav_msgs/msg/Odometry"))
    names = [name for name, _ in _sections(text)]
    # Depth first, the dependencies of each file in sorted order, each type once.
    assert names == [
        "geometry_msgs/PoseWithCovariance",
        "geometry_msgs/Pose",
        "geometry_msgs/Point",
        "geometry_msgs/Quaternion",
        "geometry_msgs/TwistWithCovariance",
        "geometry_msgs/Twist",
        "geometry_msgs/Vector3",
        "std_msgs/Header",
        "builtin_interfaces/Time",
    ]
    for name, section in _sections(text):
        assert section == msg_file_text(name)


@pytest.mark.parametrize("type_name", sorted({t.type_name for t in TOPICS} | {TF_MESSAGE_TYPE}))
def test_every_recorded_type_parses_with_an_independent_parser(type_name: str) -> None:
    text = (
        tf_message_definition() if type_name == TF_MESSAGE_TYPE else ros2msg_definition(type_name)
    )
    typestore = get_typestore(Stores.EMPTY)
    typestore.register(get_types_from_msg(text, type_name))
    assert type_name in typestore.fielddefs
    for name, _ in _sections(text):
        assert name.replace("/", "/msg/") in typestore.fielddefs


def test_missing_definition_says_what_to_install() -> None:
    with pytest.raises(MessageDefinitionNotFoundError, match="ros-jazzy-no-such-msgs"):
        ros2msg_definition("no_such_msgs/msg/Thing")
    with pytest.raises(ValueError, match="not a message type name"):
        ros2msg_definition("std_srvs/srv/Empty/Request")


def test_publish_time_comes_from_the_leading_stamp() -> None:
    odom = Odometry()
    odom.header.stamp.sec, odom.header.stamp.nanosec = 12, 345
    assert starts_with_stamp("nav_msgs/msg/Odometry")
    assert leading_stamp_ns(serialize_message(odom)) == 12_000_000_345
    assert starts_with_stamp("rosgraph_msgs/msg/Clock")
    assert not starts_with_stamp("geometry_msgs/msg/Twist")
    assert not starts_with_stamp("visualization_msgs/msg/MarkerArray")
    with pytest.raises(ValueError):
        leading_stamp_ns(b"\x00\x01\x00\x00")


def test_tf_message_round_trips_through_rosbags() -> None:
    transforms = odometry_transforms(7_250_000_000, (1.0, -2.0, 0.0), (0.0, 0.0, 0.6, 0.8))
    typestore = get_typestore(Stores.EMPTY)
    typestore.register(get_types_from_msg(tf_message_definition(), TF_MESSAGE_TYPE))
    decoded: Any = typestore.deserialize_cdr(encode_tf_message(transforms), TF_MESSAGE_TYPE)
    got = [(t.header.frame_id, t.child_frame_id) for t in decoded.transforms]
    assert got == [("map", "odom"), ("odom", "base_link"), ("base_link", "base_scan")]
    pose = decoded.transforms[1].transform
    assert (pose.translation.x, pose.translation.y, pose.rotation.z, pose.rotation.w) == (
        1.0, -2.0, 0.6, 0.8,
    )  # fmt: skip
    assert {(t.header.stamp.sec, t.header.stamp.nanosec) for t in decoded.transforms} == {
        (7, 250_000_000)
    }


# --- writer and reader (pure) ---------------------------------------------------------------


def _twist(i: int) -> bytes:
    twist = Twist()
    twist.linear.x = float(i)
    return serialize_message(twist)


def test_closed_file_reads_with_rosbags_and_mcap_ros2(tmp_path: Path) -> None:
    path = tmp_path / "w.mcap"
    with RecordingWriter(path, chunk_size_bytes=1024) as writer:
        writer.add_topic("/cmd_vel", "geometry_msgs/msg/Twist")
        writer.add_topic("/tf", TF_MESSAGE_TYPE, tf_message_definition())
        writer.add_topic("/hdagap/markers", "visualization_msgs/msg/MarkerArray")
        for i in range(100):
            writer.write("/cmd_vel", _twist(i), 1000 + i, 1000 + i)
            tf = encode_tf_message([Transform(i, "odom", "base_link", (float(i), 0.0, 0.0))])
            writer.write("/tf", tf, 1000 + i, i)
        board = MarkerBoard()
        for i in range(2):
            drawn = [goal_marker((0.35, 0.95))] if i == 0 else []
            markers = serialize_message(encode_markers(*board.update(drawn), 1000 + i))
            writer.write("/hdagap/markers", markers, 1000 + i, 1000 + i)
    recording = Recording(path)
    assert recording.complete and recording.recovered_bytes == path.stat().st_size
    assert recording.message_counts == {"/cmd_vel": 100, "/tf": 100, "/hdagap/markers": 2}
    assert [m.data for m in recording.messages(["/cmd_vel"])] == [_twist(i) for i in range(100)]
    with AnyReader([path]) as reader:
        xs = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages()]
    assert len(xs) == 202
    marker_arrays = [msg for topic, msg in xs if topic == "/hdagap/markers"]
    # The goal is drawn (ADD = 0), then deleted (DELETE = 2) once it is no longer in the set.
    assert [[(m.ns, m.id, m.action) for m in a.markers] for a in marker_arrays] == [
        [("goal", 0, 0)],
        [("goal", 0, 2)],
    ]
    decoded = list(read_ros2_messages(path))
    assert [m.ros_msg.linear.x for m in decoded if m.channel.topic == "/cmd_vel"] == list(
        range(100)
    )
    goal = next(m.ros_msg.markers[0] for m in decoded if m.channel.topic == "/hdagap/markers")
    assert (goal.ns, goal.type, goal.pose.position.x, goal.pose.position.y) == (
        "goal", 3, 0.35, 0.95,
    )  # fmt: skip


KILLED_CHUNK_BYTES = 2048


def _open_writer_with_500_twists(path: Path) -> RecordingWriter:
    """A writer of small chunks, 500 ``/cmd_vel`` written and never flushed by time: the file as
    a SIGKILL would leave it, while the writer stays open."""
    writer = RecordingWriter(path, chunk_size_bytes=KILLED_CHUNK_BYTES, flush_interval_s=3600.0)
    writer.add_topic("/cmd_vel", "geometry_msgs/msg/Twist")
    for i in range(500):
        writer.write("/cmd_vel", _twist(i), i, i)
    return writer


def test_unclosed_file_loses_at_most_the_open_chunk(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    writer = _open_writer_with_500_twists(path)
    # Read while the writer is still open: what a SIGKILL at this instant would leave behind.
    recording = Recording(path)
    assert not recording.complete
    got = [m.data for m in recording.messages()]
    assert got == [_twist(i) for i in range(len(got))]
    assert 500 - len(got) <= KILLED_CHUNK_BYTES // len(_twist(0))
    with pytest.raises(McapError), path.open("rb") as stream:
        make_reader(stream).get_summary()  # the stock seeking reader needs the footer
    writer.close()
    assert Recording(path).message_counts == {"/cmd_vel": 500}


class _Pipe(io.RawIOBase):
    """A file read as a pipe would be (no seeking): what the stock non-seeking reader gets."""

    def __init__(self, data: bytes) -> None:
        super().__init__()
        self._stream = io.BytesIO(data)

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        return self._stream.readinto(buffer)


def _stock_streaming_read(data: bytes) -> list[bytes]:
    """Messages the ``mcap`` library's non-seeking reader gets out of ``data``, CRCs checked,
    in file order, up to where the file stops making sense."""
    reader = make_reader(io.BufferedReader(_Pipe(data)), validate_crcs=True)
    assert isinstance(reader, NonSeekingReader)
    got = []
    with contextlib.suppress(EndOfFile, McapError, struct.error):  # the end of what was written
        for _, _, message in reader.iter_messages(log_time_order=False):
            got.append(message.data)
    return got


def test_killed_writer_leaves_every_complete_chunk_readable(tmp_path: Path) -> None:
    """What a SIGKILL leaves, at any instant, also torn in the middle of a chunk's write: every
    reader that does not need the footer reads all complete chunks; rosbags needs the footer
    and reads the recovered copy."""
    path = tmp_path / "killed.mcap"
    writer = _open_writer_with_500_twists(path)
    left = path.read_bytes()
    chunk_ends = []
    with path.open("rb") as stream, contextlib.suppress(EndOfFile):
        for record in StreamReader(stream, emit_chunks=True).records:
            if isinstance(record, Chunk):
                chunk_ends.append(stream.tell())
    writer.close()
    assert len(chunk_ends) > 3
    torn = left[: chunk_ends[-1] - 10]  # killed while the last chunk was being written
    for data, complete_chunks in ((left, len(chunk_ends)), (torn, len(chunk_ends) - 1)):
        (tmp_path / "left.mcap").write_bytes(data)
        ours = [m.data for m in Recording(tmp_path / "left.mcap").messages()]
        stock = _stock_streaming_read(data)
        assert ours == stock == [_twist(i) for i in range(len(stock))]
        # Complete chunks hold about KILLED_CHUNK_BYTES // message-record bytes each; nothing
        # else is lost.
        per_chunk = len(stock) / complete_chunks
        assert 500 - len(stock) <= 2 * per_chunk
        with pytest.raises(AnyReaderError), AnyReader([tmp_path / "left.mcap"]) as bag:
            bag.message_count  # noqa: B018 - opening is what fails
        fixed = tmp_path / "fixed.mcap"
        fixed.unlink(missing_ok=True)
        assert main(["recover", str(tmp_path / "left.mcap"), "-o", str(fixed)]) == 0
        with AnyReader([fixed]) as bag:
            twists = [bag.deserialize(raw, c.msgtype) for c, _, raw in bag.messages()]
        assert [t.linear.x for t in twists] == [float(i) for i in range(len(stock))]
    assert main(["recover", str(tmp_path / "left.mcap"), "-o", str(fixed)]) == 2  # exists


def test_open_chunk_is_closed_after_the_flush_interval(tmp_path: Path) -> None:
    now = [0.0]
    path = tmp_path / "slow.mcap"
    writer = RecordingWriter(path, flush_interval_s=1.0, monotonic=lambda: now[0])
    writer.add_topic("/cmd_vel", "geometry_msgs/msg/Twist")
    writer.write("/cmd_vel", _twist(0), 0, 0)
    now[0] = 0.9
    writer.flush_if_due()
    assert Recording(path).message_counts == {}  # the channel is in the open chunk too
    now[0] = 1.0
    writer.flush_if_due()
    assert Recording(path).message_counts == {"/cmd_vel": 1}
    writer.close()


def test_topic_selection() -> None:
    assert select_topics(None) == TOPICS
    assert [t.name for t in select_topics("/odom, /scan,/odom")] == ["/odom", "/scan"]
    with pytest.raises(ValueError, match=r"unknown topic.*/nope.*known: /scan"):
        select_topics("/scan,/nope")


# --- the recorder node (subprocesses) -------------------------------------------------------


def test_records_fixture_publisher_and_closes_on_sigint(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    out = tmp_path / "run.mcap"
    n = 30
    recorder = _start_recorder(ros_env, out, "--ros-args", "-p", "use_sim_time:=true")
    try:
        _publish(ros_env, n, 0.01, FIXTURE_TOPICS)
        time.sleep(0.3)  # acknowledged is not yet written: let the callbacks run
    finally:
        assert _stop(recorder, signal.SIGINT) == 0, (tmp_path / "recorder.log").read_text()

    recording = Recording(out)
    assert recording.complete
    expected = dict.fromkeys(FIXTURE_TOPICS, n) | {"/tf": n}
    assert {t: c for t, c in recording.message_counts.items() if c} == expected
    assert set(recording.topics) == {t.name for t in TOPICS} | {"/tf"}

    with out.open("rb") as stream:
        mcap_reader = make_reader(stream)
        assert mcap_reader.get_header().profile == "ros2"
        summary = mcap_reader.get_summary()
    assert summary is not None
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    for schema in summary.schemas.values():
        assert schema.encoding == "ros2msg"
        expected_text = (
            tf_message_definition()
            if schema.name == TF_MESSAGE_TYPE
            else ros2msg_definition(schema.name)
        )
        assert schema.data.decode() == expected_text

    counts: Counter[str] = Counter()
    with AnyReader([out]) as bag:
        for connection, _, raw in bag.messages():
            bag.deserialize(raw, connection.msgtype)
            counts[connection.topic] += 1
    assert counts == expected

    odom_stamps: list[int] = []
    tf_messages = []
    for message in read_ros2_messages(out):
        topic = message.channel.topic
        if topic in STAMPED:
            header = (
                message.ros_msg.transforms[0].header if topic == "/tf" else message.ros_msg.header
            )
            assert message.publish_time_ns == header.stamp.sec * 10**9 + header.stamp.nanosec
            # Sim time: logged at the last /clock received, which on a loaded machine may be a
            # few steps off the message's own (topics travel independently).
            assert abs(message.publish_time_ns - message.log_time_ns) <= 10 * STEP_NS
        elif topic == "/clock":
            clock_ns = message.ros_msg.clock.sec * 10**9 + message.ros_msg.clock.nanosec
            assert message.log_time_ns == message.publish_time_ns == clock_ns
        else:
            assert message.publish_time_ns == message.log_time_ns
        if topic == "/odom":
            odom_stamps.append(message.publish_time_ns)
        if topic == "/tf":
            tf_messages.append(message)
    assert len(tf_messages) == len(odom_stamps) == n
    for i, message in enumerate(sorted(tf_messages, key=lambda m: m.publish_time_ns)):
        transforms = message.ros_msg.transforms
        assert [(t.header.frame_id, t.child_frame_id) for t in transforms] == [
            ("map", "odom"), ("odom", "base_link"), ("base_link", "base_scan"),
        ]  # fmt: skip
        assert transforms[1].transform.translation.x == pytest.approx(0.1 * i)
        assert transforms[1].transform.rotation.w == pytest.approx(math.cos(0.05 * i))
        assert message.publish_time_ns == sorted(odom_stamps)[i]


def test_recorder_reports_the_writers_it_has_matched(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    recorder = _start_recorder(ros_env, tmp_path / "run.mcap")
    try:
        done = subprocess.run(
            [sys.executable, "-c", MATCH_FOLLOWER],
            env=ros_env,
            capture_output=True,
            timeout=TIMEOUT_S * 2,
            check=False,
        )
    finally:
        assert _stop(recorder, signal.SIGINT) == 0, (tmp_path / "recorder.log").read_text()
    assert done.returncode == 0, done.stderr.decode()
    reports = [json.loads(line) for line in done.stdout.decode().splitlines()]
    # Every recorded topic is reported, with the writers matched at the time.
    assert [set(r) for r in reports] == [{t.name for t in TOPICS}] * 3
    assert [(r["/hdagap/tracks"], r["/cmd_vel"], r["/scan"]) for r in reports] == [
        (0, 0, 0), (1, 1, 0), (0, 1, 0),
    ]  # fmt: skip


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="Linux thread affinities")
@pytest.mark.parametrize("affinity", ["planning", "any"])
def test_recorder_keeps_off_the_control_cpu(
    tmp_path: Path, ros_env: dict[str, str], affinity: str
) -> None:
    # Every thread of the recorder, DDS's included, runs on the CPUs of its --cpu-affinity: by
    # default the planning ones, not the last CPU, where the control path runs.
    args = () if affinity == "planning" else ("--cpu-affinity", affinity)
    recorder = _start_recorder(ros_env, tmp_path / "run.mcap", *args)
    log = tmp_path / "recorder.log"
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while "recording" not in log.read_text() and time.monotonic() < deadline:
            assert recorder.poll() is None, log.read_text()
            time.sleep(0.05)
        affinities = thread_affinities(recorder.pid)
    finally:
        assert _stop(recorder, signal.SIGINT) == 0, log.read_text()
    assert len(affinities) > 1  # the participant's threads exist by then
    seen = {frozenset(cpus) for cpus in affinities.values()}
    assert seen == {frozenset(affinity_cpus(affinity, os.sched_getaffinity(0)))}


def test_sigkill_loses_at_most_the_last_chunk(tmp_path: Path, ros_env: dict[str, str]) -> None:
    # UDP only, so the killed recorder leaves no Fast DDS shared-memory files behind.
    env = ros_env | {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
        "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4",
    }
    out = tmp_path / "killed.mcap"
    chunk, n = 4096, 400
    recorder = _start_recorder(
        env, out, "--topics", "/cmd_vel", "--chunk-size", str(chunk), "--flush-interval", "60"
    )
    try:
        _publish(env, n, 0.001, ("/cmd_vel",))
        time.sleep(0.5)
    finally:
        assert _stop(recorder, signal.SIGKILL) == -signal.SIGKILL

    recovered = tmp_path / "recovered.mcap"
    recording = recover(out, recovered)
    assert not recording.complete
    xs = [m.ros_msg.linear.x for m in read_ros2_messages(recovered)]
    # Everything before the open chunk, in order; the open chunk held at most `chunk` bytes.
    assert xs == [float(i) for i in range(len(xs))]
    lost = n - len(xs)
    print(f"SIGKILL: {len(xs)} of {n} messages recovered from {recording.recovered_bytes} B")
    assert 0 <= lost <= chunk // len(_twist(0))
    with AnyReader([recovered]) as reader:
        assert reader.message_count == len(xs)
    assert _stock_streaming_read(out.read_bytes()) == [_twist(i) for i in range(len(xs))]
