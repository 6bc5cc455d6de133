"""Simulator node: the crowd world as a robot's sensors, driven by ``/cmd_vel``.

Each step publishes ``/clock``, ``/odom``, ``/hdagap/ground_truth`` at the step's time,
``/hdagap/clearance`` (the true clearance over the step that led there) and, last, ``/scan``
(sensor QoS);
``/goal_pose`` is latched once. The world then advances one ``dt`` with the
command it has:

* real time (``real_time_factor`` f): a step every ``dt / f`` wall seconds with the latest
  ``/cmd_vel`` (a zero one if none came within ``cmd_timeout_s`` of sim time);
* ``lockstep``: once the control step answered: the safety node's command stamped with the
  step (:data:`~hdagap_bringup.graph.STAMPED_CMD_TOPIC`) and (``wait_for_planner``) the
  planner's report of the step, so the episode is exactly the in-process one whatever the
  machine load. A step not answered within ``lockstep_retry_s`` is published again (the nodes
  answer a repeated step without handling it twice).

Before the first step the node waits for the ``wait_for_nodes`` to be up (their subscriptions
visible, the simulator's writers matched by their readers, each node's readers matched with every
writer of their topics, as the node reports on
:data:`~hdagap_msgs_py.topics.READERS_MATCHED_TOPIC`, and, with the recorder among them, every
writer of theirs matched by the recorder), then ``settle_s`` for discovery among them. At
the end of the episode it writes ``result_file`` (outcome, trajectory, latencies and, for a
failure, its mode and the agent a collision hit) and exits 0; a node that does not answer within
``lockstep_timeout_s`` ends the run with exit code 3. To classify a failure as the in-process
benchmark does (:mod:`hdagap_bringup.failures`) it needs what the stack tracked in the last
seconds: only once the episode has failed, and for evaluation only, it reads the tracking node's
kept history of ``/hdagap/tracks`` (the writer keeps 100 tables for a late reader), waiting at
most ``classify_timeout_s``; no reader of its own slows the stack during the episode. The
latency of a step is the wall time from its scan's publication to the arrival on ``/cmd_vel`` of
the command computed from it (the stamped copy, which follows it, names the step; a repeated
step is not timed).
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan, PointCloud2
from std_msgs.msg import Float64, String

from hdagap_bringup.failures import ClassifierParams, FailureWindow, StepRecord
from hdagap_bringup.graph import (
    NODES,
    PLANNER_DONE_TOPIC,
    STAMPED_CMD_TOPIC,
    SUBSCRIPTIONS,
    default_parameters,
    scenario_of,
    unmatched_readers,
    unmatched_writers,
)
from hdagap_bringup.jsonio import strict_json
from hdagap_bringup.node_runtime import EXIT_FAILURE, EXIT_OK, GraphNode, run_node
from hdagap_bringup.ros_types import qos_profile
from hdagap_msgs_py import codecs
from hdagap_msgs_py.topics import (
    CLEARANCE,
    CLOCK,
    CMD_VEL,
    GOAL_POSE,
    GROUND_TRUTH,
    LATCHED_QOS,
    ODOM,
    READERS_MATCHED_TOPIC,
    RELIABLE_QOS,
    SCAN,
    TOPICS_BY_NAME,
    TRACKS,
)
from hdagap_msgs_py.types import STOP, FloatArray, VelocityCommand
from hdagap_msgs_py.wire import ns_from_s
from hdagap_sim.world import CrowdWorld

LATENCY_BACKLOG = 100
"""Steps whose command may still come (real time: a late answer is still timed)."""


class SimNode(GraphNode):
    def __init__(self) -> None:
        super().__init__("sim", default_parameters("sim"))
        p = self.params
        self.scenario = scenario_of(p)
        self.seed = self.integer("seed")
        self.world = CrowdWorld(self.scenario, self.seed)
        self.lockstep = bool(p["lockstep"])
        self.wait_for_planner = self.lockstep and bool(p["wait_for_planner"])
        self.step_period_s = self.scenario.dt_s / self.number("real_time_factor")
        self.expected_nodes = [n.strip() for n in str(p["wait_for_nodes"]).split(",") if n.strip()]

        self.clock_pub = self.publisher(Clock, CLOCK)
        self.odom_pub = self.publisher(Odometry, ODOM)
        self.scan_pub = self.publisher(LaserScan, SCAN)
        self.goal_pub = self.publisher(PoseStamped, GOAL_POSE)
        self.clearance_pub = (
            self.publisher(Float64, CLEARANCE) if p["publish_ground_truth"] else None
        )
        self.truth_pub = (
            self.publisher(PointCloud2, GROUND_TRUTH) if p["publish_ground_truth"] else None
        )
        self.cmd_sub = self.subscribe(Twist, CMD_VEL, self.on_cmd_vel)
        self.stamped_cmd_sub = self.subscribe(
            TwistStamped, STAMPED_CMD_TOPIC, self.on_stamped_cmd, RELIABLE_QOS
        )
        self.done_sub = (
            self.subscribe(Clock, PLANNER_DONE_TOPIC, self.on_planner_done, RELIABLE_QOS)
            if self.wait_for_planner
            else None
        )

        # One latched report per node: a history for all of them, none overwriting another's.
        self.readers_matched: dict[str, dict[str, int]] = {}
        self.subscribe(
            String,
            READERS_MATCHED_TOPIC,
            self.on_readers_matched,
            replace(LATCHED_QOS, depth=len(NODES)),
        )

        self.cmd: VelocityCommand = STOP
        self.cmd_received_wall = -float("inf")
        self.cmd_received_perf = -float("inf")
        self.answer: VelocityCommand | None = None
        self.planner_done_ns = -1
        self.phase = "starting"
        self.phase_since = time.monotonic()
        self.step_ns = 0
        self.step_msgs: tuple[Any, ...] = ()
        self.published_wall_monotonic = 0.0
        self.first_published_wall = 0.0
        self.scan_published: dict[int, float] = {}
        self.repeats = 0
        self.next_step_wall = 0.0
        self.latency_s: list[float] = []
        self.robot_xy_m: list[list[float]] = [self.world.robot.position.tolist()]
        self.yaw_rate_radps = 0.0
        self.started_wall = 0.0
        # The failure classifier's last seconds (ground truth), each with its scan's stamp; the
        # tracks come from the tracking node's history once the episode has failed.
        self.failure_params = ClassifierParams.for_scenario(self.scenario)
        self.failure_steps: deque[tuple[int, StepRecord]] = deque(
            maxlen=self.failure_params.window_steps
        )
        self.track_msgs: dict[int, PointCloud2] = {}
        self.classify_deadline = 0.0
        self.wall_s = 0.0
        self.goal_pub.publish(codecs.encode_goal(self.world.goal_xy_m, 0))

    # --- callbacks ---

    def on_cmd_vel(self, msg: Twist) -> None:
        self.cmd = codecs.decode_twist(msg)
        self.cmd_received_wall = time.monotonic()
        self.cmd_received_perf = time.perf_counter()

    def on_stamped_cmd(self, msg: TwistStamped) -> None:
        stamp_ns = codecs.ns_of(msg.header.stamp)
        cmd = codecs.decode_twist(msg.twist)
        published = self.scan_published.pop(stamp_ns, None)
        if published is not None:
            # The safety node publishes the command on /cmd_vel, then its stamped copy: the
            # same command received on /cmd_vel since the scan went out is that step's arrival.
            # Otherwise (the copy overtook it) the copy's arrival, later, is the latency.
            on_cmd_vel = cmd == self.cmd and self.cmd_received_perf >= published
            arrived = self.cmd_received_perf if on_cmd_vel else time.perf_counter()
            self.latency_s.append(arrived - published)
        if stamp_ns == self.step_ns:
            self.answer = cmd

    def on_tracks(self, msg: PointCloud2) -> None:
        self.track_msgs[codecs.ns_of(msg.header.stamp)] = msg

    def on_readers_matched(self, msg: String) -> None:
        report = json.loads(msg.data)
        self.readers_matched[str(report["node"])] = {
            str(k): int(v) for k, v in report["matched"].items()
        }

    def on_planner_done(self, msg: Clock) -> None:
        self.planner_done_ns = max(self.planner_done_ns, codecs.decode_clock(msg))

    # --- stepping ---

    def poll(self) -> None:
        now = time.monotonic()
        if self.phase == "starting":
            missing = self.missing_nodes()
            if not missing:
                self.phase, self.phase_since = "settling", now
            elif now - self.phase_since > self.number("startup_timeout_s"):
                self.fail(f"nodes not up after startup_timeout_s: {', '.join(missing)}")
        elif self.phase == "settling":
            if now - self.phase_since >= self.number("settle_s"):
                self.phase = "running"
                self.started_wall = now
                self.next_step_wall = now + self.step_period_s
                self.publish_step()
        elif self.phase == "classifying":
            last = self.failure_steps[-1][0] if self.failure_steps else 0
            if max(self.track_msgs, default=-1) >= last or now >= self.classify_deadline:
                self.write_result()
        elif self.phase == "running":
            if self.lockstep:
                self.poll_lockstep(now)
            elif now >= self.next_step_wall:
                # A stale command is a lost link: the robot's watchdog stops it.
                fresh = now - self.cmd_received_wall <= self.number("cmd_timeout_s") * (
                    self.step_period_s / self.scenario.dt_s
                )
                self.next_step_wall = max(self.next_step_wall + self.step_period_s, now)
                self.advance(self.cmd if fresh else STOP)

    def poll_timeout_s(self) -> float:
        if self.phase == "running" and not self.lockstep:
            return min(max(self.next_step_wall - time.monotonic(), 0.0), super().poll_timeout_s())
        return super().poll_timeout_s()

    def poll_lockstep(self, now: float) -> None:
        planner_ok = not self.wait_for_planner or self.planner_done_ns >= self.step_ns
        if self.answer is not None and planner_ok:
            self.advance(self.answer)
            return
        if now - self.first_published_wall > self.number("lockstep_timeout_s"):
            missing = ([] if self.answer is not None else [f"{STAMPED_CMD_TOPIC} (safety)"]) + (
                [] if planner_ok else [f"{PLANNER_DONE_TOPIC} (planner)"]
            )
            self.fail(
                f"lockstep: no {' and no '.join(missing)} for step {self.world.step_index} "
                "within lockstep_timeout_s"
            )
        elif now - self.published_wall_monotonic > self.number("lockstep_retry_s"):
            self.repeats += 1
            self.get_logger().info(
                f"step {self.world.step_index} not answered yet: publishing it again"
            )
            self.publish_messages(repeat=True)

    def missing_nodes(self) -> list[str]:
        """Expected nodes whose contract subscriptions are not all visible yet."""
        present = set(self.get_node_names())
        missing = []
        for name in self.expected_nodes:
            wanted = set(SUBSCRIPTIONS.get(name, ()))
            if name not in present:
                missing.append(name)
                continue
            try:
                topics = {t for t, _ in self.get_subscriber_names_and_types_by_node(name, "/")}
            except Exception:  # the node left the graph between the two queries
                topics = set()
            if not wanted <= topics:
                missing.append(name)
        # Visible in the graph is not yet matched: what the simulator publishes before its
        # subscribers' readers have matched its writers is lost to them (and to the recording).
        for topic, publisher in self.contract_publishers():
            readers = sum(topic in SUBSCRIPTIONS.get(name, ()) for name in self.expected_nodes)
            matched = publisher.get_subscription_count()
            if matched < readers:
                missing.append(f"{readers - matched} reader(s) of {topic}")
        missing.extend(
            unmatched_readers(self.readers_matched, self.expected_nodes, self.own_topics())
        )
        missing.extend(self.writers_unmatched_by_recorder())
        if self.lockstep and not self.stamped_cmd_sub.get_publisher_count():
            missing.append(f"a {STAMPED_CMD_TOPIC} publisher")
        if self.done_sub is not None and not self.done_sub.get_publisher_count():
            missing.append(f"a {PLANNER_DONE_TOPIC} publisher")
        return missing

    def writers_unmatched_by_recorder(self) -> list[str]:
        """What the recorder (if expected) has not matched yet of the graph's writers."""
        if "recorder" not in self.expected_nodes:
            return []
        return unmatched_writers(
            self.readers_matched.get("recorder"), self.expected_nodes, self.own_topics()
        )

    def own_topics(self) -> list[str]:
        """The contract topics the simulator writes (one writer each)."""
        return [topic for topic, _ in self.contract_publishers()] + [GOAL_POSE]

    def contract_publishers(self) -> list[tuple[str, Any]]:
        """The simulator's publishers of contract topics, by topic."""
        pubs = [(CLOCK, self.clock_pub), (ODOM, self.odom_pub), (SCAN, self.scan_pub)]
        if self.truth_pub is not None:
            pubs.append((GROUND_TRUTH, self.truth_pub))
        if self.clearance_pub is not None:
            pubs.append((CLEARANCE, self.clearance_pub))
        return pubs

    def advance(self, cmd: VelocityCommand) -> None:
        self.yaw_rate_radps = cmd.angular_z_radps
        outcome = self.world.step(cmd)
        self.failure_steps.append((self.step_ns, StepRecord.of_world(self.world, np.empty((0, 2)))))
        self.robot_xy_m.append(self.world.robot.position.tolist())
        if outcome == "running":
            self.publish_step()
        else:
            self.finish()

    def publish_step(self) -> None:
        """Publish the world as it is now: one control step."""
        world = self.world
        self.step_ns = ns_from_s(world.time_s)
        self.answer = None
        odom = codecs.encode_odometry(
            world.odometry(),
            yaw_rate_radps=self.yaw_rate_radps if self.scenario.robot_model == "unicycle" else 0.0,
        )
        # The scan is drawn once per step (its noise comes from the world's sensor stream).
        scan = codecs.encode_scan(world.scan(), scan_time_s=self.scenario.dt_s)
        truth = (
            codecs.encode_ground_truth(world.ground_truth(), self.step_ns)
            if self.truth_pub is not None
            else None
        )
        self.step_msgs = (codecs.encode_clock(self.step_ns), odom, scan, truth)
        self.first_published_wall = time.monotonic()
        self.publish_messages(repeat=False)

    def publish_messages(self, repeat: bool) -> None:
        clock, odom, scan, truth = self.step_msgs
        self.clock_pub.publish(clock)
        self.odom_pub.publish(odom)
        # The evaluation's topics before the scan: the stack's hops after it need the cores.
        if truth is not None and self.truth_pub is not None:
            self.truth_pub.publish(truth)
        if self.clearance_pub is not None:
            self.clearance_pub.publish(Float64(data=self.world.clearance_m))
        self.published_wall_monotonic = time.monotonic()
        if repeat:
            # Its latency would count the wait: only first answers are timed.
            self.scan_published.pop(self.step_ns, None)
        else:
            if len(self.scan_published) > LATENCY_BACKLOG:
                del self.scan_published[min(self.scan_published)]
            self.scan_published[self.step_ns] = time.perf_counter()
        self.scan_pub.publish(scan)

    def fail(self, reason: str) -> None:
        self.get_logger().error(reason)
        self.exit_code = EXIT_FAILURE

    def finish(self) -> None:
        world = self.world
        self.wall_s = time.monotonic() - self.started_wall
        self.get_logger().info(
            f"{world.outcome} after {world.step_index} steps ({world.time_s:.1f} s sim, "
            f"{self.wall_s:.1f} s wall, {world.step_index / max(self.wall_s, 1e-9):.0f} steps/s)"
        )
        if world.outcome == "success":
            self.write_result()
            return
        # Evaluation only: the tracks the stack had, read after the fact from the writer's
        # history, the way the recorder reads it (transient local, deep enough for all of it);
        # nothing goes back to the stack.
        spec = TOPICS_BY_NAME[TRACKS].qos
        self.create_subscription(
            PointCloud2,
            TRACKS,
            self.on_tracks,
            qos_profile(spec, min_depth=spec.recorder_history, role="recorder"),
        )
        self.phase = "classifying"
        self.classify_deadline = time.monotonic() + self.number("classify_timeout_s")

    def tracks_at(self, stamp_ns: int) -> FloatArray | None:
        """Centres of the tracks computed from the scan stamped ``stamp_ns`` (or, if that table
        is not in the history, the latest before it); ``None`` if the history has none."""
        earlier = [stamp for stamp in self.track_msgs if stamp <= stamp_ns]
        if not earlier:
            return None
        tracks = codecs.decode_tracks(self.track_msgs[max(earlier)])
        return np.column_stack([tracks["x"], tracks["y"]])

    def classified_failure(self) -> tuple[str | None, int | None]:
        """The failure mode and the agent a collision hit; no mode if no tracks came."""
        outcome = self.world.outcome
        window = FailureWindow(self.failure_params)
        for stamp_ns, step in self.failure_steps:
            tracks = self.tracks_at(stamp_ns)
            if tracks is not None:
                window.add(replace(step, tracks_xy_m=tracks))
        if not window.steps:
            self.get_logger().warning(
                f"no {TRACKS} history within classify_timeout_s: the {outcome} is not classified"
            )
            for _, step in self.failure_steps:
                window.add(step)
            return None, window.hit_agent_id(outcome)
        return window.classify(outcome), window.hit_agent_id(outcome)

    def write_result(self) -> None:
        path = str(self.params["result_file"])
        if path:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(strict_json(self.result(self.wall_s)))
        self.exit_code = EXIT_OK

    def result(self, wall_s: float) -> dict[str, Any]:
        world = self.world
        failure_mode, hit_agent_id = (
            (None, None) if world.outcome == "success" else self.classified_failure()
        )
        return {
            "scenario": self.scenario.name,
            "seed": self.seed,
            "lockstep": self.lockstep,
            "outcome": world.outcome,
            "steps": world.step_index,
            "time_s": world.time_s,
            "min_clearance_m": world.min_clearance_m,
            "failure_mode": failure_mode,
            "hit_agent_id": hit_agent_id,
            "recording_start_s": world.recording_start_s,
            "wall_s": wall_s,
            "robot_xy_m": self.robot_xy_m,
            "latency_s": self.latency_s,
            "repeated_steps": self.repeats,
        }


def main() -> int:
    return run_node(SimNode)


if __name__ == "__main__":
    raise SystemExit(main())
