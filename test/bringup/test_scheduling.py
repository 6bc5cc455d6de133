"""CPU scheduling of the node processes (:mod:`hdagap_bringup.scheduling`).

A process that lowers its own policy cannot always raise it again, so each case runs in a
subprocess of its own.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from hdagap_bringup import graph
from hdagap_bringup.scheduling import SCHEDULING_POLICIES, apply_process_scheduling

pytestmark = pytest.mark.skipif(
    not hasattr(os, "SCHED_IDLE") or not os.path.isdir("/proc/self/task"),
    reason="Linux scheduling policies",
)


def _run(code: str, env: dict[str, str] | None = None) -> dict[str, object]:
    """Run ``code`` in a fresh interpreter; it prints one JSON object as its last line."""
    done = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def test_every_thread_takes_the_policy_and_later_threads_inherit_it() -> None:
    result = _run(
        """
        import json, os, threading
        from hdagap_bringup.scheduling import apply_process_scheduling, thread_policies
        stop = threading.Event()
        before = [threading.Thread(target=stop.wait) for _ in range(3)]
        for t in before:
            t.start()
        applied = apply_process_scheduling("idle")
        later = threading.Thread(target=stop.wait)
        later.start()
        policies = thread_policies()
        stop.set()
        print(json.dumps({"applied": applied, "policies": sorted(policies.values()),
                          "idle": os.SCHED_IDLE}))
        """
    )
    assert result["applied"] is True
    # The main thread, three threads started before and one after.
    assert result["policies"] == [result["idle"]] * 5


@pytest.mark.parametrize("policy", ["normal", "batch"])
def test_other_policies(policy: str) -> None:
    result = _run(
        f"""
        import json, os
        from hdagap_bringup.scheduling import apply_process_scheduling, thread_policies
        applied = apply_process_scheduling({policy!r})
        policies = sorted(set(thread_policies().values()))
        print(json.dumps({{"applied": applied, "policies": policies}}))
        """
    )
    expected = {"normal": os.SCHED_OTHER, "batch": os.SCHED_BATCH}[policy]
    assert result == {"applied": True, "policies": [expected]}


def test_an_unknown_policy_is_refused_before_anything_changes() -> None:
    with pytest.raises(ValueError, match="realtime"):
        apply_process_scheduling("realtime")
    with pytest.raises(graph.ParameterError, match="scheduling"):
        graph.check_node("planner", {**graph.default_parameters("planner"), "scheduling": "fast"})


def test_planning_runs_idle_and_the_control_path_normal_by_default() -> None:
    defaults = {node: graph.default_parameters(node).get("scheduling") for node in graph.NODES}
    assert defaults == {
        "sim": "normal",
        "tracking": "normal",
        "uncertainty": "idle",
        "planner": "idle",
        "safety": "normal",
        "recorder": None,
    }
    assert set(defaults.values()) - {None} <= set(SCHEDULING_POLICIES)


def test_a_node_applies_its_scheduling_parameter(ros_env: dict[str, str]) -> None:
    """The real node start-up path: parameters declared, then the policy on every thread,
    the DDS threads of the participant included (the tracking node defaults to normal)."""
    result = _run(
        """
        import json, os, sys
        import rclpy
        from hdagap_bringup.graph import default_parameters
        from hdagap_bringup.node_runtime import GraphNode
        from hdagap_bringup.scheduling import thread_policies
        rclpy.init(args=["x", "--ros-args", "-p", "scheduling:=idle"])
        before = len(thread_policies())
        node = GraphNode("tracking", default_parameters("tracking"))
        policies = thread_policies()
        node.destroy_node()
        rclpy.shutdown()
        print(json.dumps({"threads": len(policies), "before": before,
                          "policies": sorted(set(policies.values())), "idle": os.SCHED_IDLE}))
        """,
        env=ros_env,
    )
    assert result["threads"] > result["before"]  # the participant's threads exist by then
    assert result["policies"] == [result["idle"]]
