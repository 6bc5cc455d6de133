"""The orchestrator's monitor: it takes its messages once per turn and loses none it counts."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import rclpy
from geometry_msgs.msg import Twist
from rclpy.context import Context
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from hdagap_bringup.node_runtime import qos_for
from hdagap_bringup.orchestrator import CMD_HISTORY, Monitor, free_domain_id
from hdagap_msgs_py.topics import CMD_VEL, TRACKS


@pytest.fixture
def domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    with free_domain_id() as domain_id:
        yield domain_id


@pytest.fixture
def talker(domain: int) -> Iterator[Node]:
    context = Context()
    rclpy.init(context=context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("talker", context=context)
    yield node
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def test_every_command_of_a_turn_is_counted(domain: int, talker: Node) -> None:
    monitor = Monitor(domain, {}, None)
    try:
        pub = talker.create_publisher(Twist, CMD_VEL, qos_for(CMD_VEL, role="writer"))
        deadline = time.monotonic() + 10.0
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pub.get_subscription_count() == 1
        sent = CMD_HISTORY - 10  # more than the contract's depth of 10, all within one turn
        for _ in range(sent):
            pub.publish(Twist())
        time.sleep(0.3)
        monitor.take()
        assert monitor.commands == sent
    finally:
        monitor.close()


def test_the_simulators_clearance_spares_the_monitor_the_tracks(domain: int) -> None:
    for watch_tracks in (True, False):
        monitor = Monitor(domain, {}, None, watch_tracks=watch_tracks)
        try:
            topics = {sub.topic_name for sub in monitor.node.subscriptions}
            assert (TRACKS in topics) is watch_tracks
            assert CMD_VEL in topics
        finally:
            monitor.close()
