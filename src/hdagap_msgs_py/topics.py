"""The graph's contract: topic names, their ROS message types, QoS and frame ids.

Pure data (no rclpy import): nodes build their QoS profiles from :class:`QosSpec`, the recorder
and the player take their topic list from :data:`TOPICS`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

SCAN = "/scan"
ODOM = "/odom"
GOAL_POSE = "/goal_pose"
CLOCK = "/clock"
CMD_VEL = "/cmd_vel"
TF = "/tf"
TRACKS = "/hdagap/tracks"
SAFE_DISTANCES = "/hdagap/safe_distances"
PLAN = "/hdagap/plan"
MARKERS = "/hdagap/markers"
GROUND_TRUTH = "/hdagap/ground_truth"
CLEARANCE = "/hdagap/clearance"

READERS_MATCHED_TOPIC = "/hdagap/readers_matched"
"""Every node of the graph, the recorder too (``std_msgs/String``, latched; JSON ``{"node": name,
"matched": {topic: writers matched}}``): how many writers each of its readers of contract topics
has matched, published when that changes. The simulator starts stepping only once every node it
waits for has matched the writers of the topics it reads: the nodes' writers do not wait for
their readers, and a plan or a track table sent before its reader matched is lost to it (in
lockstep the episode would then differ from the in-process one). Likewise the recorder must have
matched every writer of those nodes (:data:`hdagap_bringup.graph.PUBLICATIONS`): a writer
matched later than its history lasts (100 messages, under a second of a lockstep run) would lose
the run's first messages to the recording. Not part of the recorded contract."""

FRAME_MAP = "map"
FRAME_ODOM = "odom"
FRAME_BASE_LINK = "base_link"
FRAME_BASE_SCAN = "base_scan"


@dataclass(frozen=True)
class QosSpec:
    """What a node needs to build an ``rclpy.qos.QoSProfile`` for a topic.

    Attributes:
        reliability: ``best_effort`` for sensor data, ``reliable`` otherwise.
        depth: history depth (keep-last).
        transient_local: whether late joiners get the last message (latched, e.g. the goal).
        recorder_history: for topics only the graph's own nodes write: writers keep this many
            messages for a late-matching recorder (transient local), which subscribes transient
            local; the nodes' readers stay volatile, so they never see old messages. 0: off.
    """

    reliability: Literal["reliable", "best_effort"] = "reliable"
    depth: int = 10
    transient_local: bool = False
    recorder_history: int = 0


SENSOR_QOS = QosSpec("best_effort", depth=5)
RELIABLE_QOS = QosSpec("reliable", depth=10)
LATCHED_QOS = QosSpec("reliable", depth=1, transient_local=True)
NODE_OUTPUT_QOS = QosSpec("reliable", depth=10, recorder_history=100)
"""Reliable, and kept for the recorder: DDS discovery under load can match a writer with the
recorder only after the writer's first messages went out; this history delivers them then."""


@dataclass(frozen=True)
class TopicSpec:
    """One graph topic: its name, ROS type (``pkg/msg/Name``) and QoS."""

    name: str
    type_name: str
    qos: QosSpec


TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec(SCAN, "sensor_msgs/msg/LaserScan", SENSOR_QOS),
    TopicSpec(ODOM, "nav_msgs/msg/Odometry", RELIABLE_QOS),
    TopicSpec(GOAL_POSE, "geometry_msgs/msg/PoseStamped", LATCHED_QOS),
    TopicSpec(CLOCK, "rosgraph_msgs/msg/Clock", RELIABLE_QOS),
    TopicSpec(CMD_VEL, "geometry_msgs/msg/Twist", NODE_OUTPUT_QOS),
    TopicSpec(TRACKS, "sensor_msgs/msg/PointCloud2", NODE_OUTPUT_QOS),
    TopicSpec(SAFE_DISTANCES, "sensor_msgs/msg/PointCloud2", NODE_OUTPUT_QOS),
    TopicSpec(PLAN, "nav_msgs/msg/Path", NODE_OUTPUT_QOS),
    TopicSpec(MARKERS, "visualization_msgs/msg/MarkerArray", NODE_OUTPUT_QOS),
    TopicSpec(GROUND_TRUTH, "sensor_msgs/msg/PointCloud2", NODE_OUTPUT_QOS),
    TopicSpec(CLEARANCE, "std_msgs/msg/Float64", NODE_OUTPUT_QOS),
)
"""Every topic of the graph, all recorded. ``/tf`` is not among them: no tf2_msgs wheel exists,
so the recorder writes it itself from ``/odom``. :data:`GROUND_TRUTH` and :data:`CLEARANCE` (the
true robot-agent clearance over each step, m: centre distance minus the collision distance) are
the simulator's, for evaluation and display only."""

TOPICS_BY_NAME = {t.name: t for t in TOPICS}

SENSOR_INPUTS = (SCAN, ODOM, CLOCK, GOAL_POSE)
"""What a robot (or the simulator) provides; ``replay --live-stack`` plays only these."""
