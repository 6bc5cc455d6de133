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
from hdagap_bringup.scheduling import (
    CPU_AFFINITIES,
    SCHEDULING_POLICIES,
    affinity_cpus,
    apply_process_affinity,
    apply_process_scheduling,
)

pytestmark = pytest.mark.skipif(
    not hasattr(os, "SCHED_IDLE") or not os.path.isdir("/proc/self/task"),
    reason="Linux scheduling policies",
)


def _run(code: str, env: dict[str, str] | None = None) -> dict[str, object]:
    """Run ``code`` in a fresh interpreter; it prints one JSON object as its last line.

    The interpreter is a session of its own, as the orchestrator starts every node: with the
    kernel's autogroup it is then a scheduling group of its own too. In the test's session, a
    process set to ``idle`` waits behind any busy program there (a benchmark running beside
    the tests), longer than the test waits.
    """
    done = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=False,
        start_new_session=True,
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


def test_batch_and_normal_which_leaves_the_process_as_it_is() -> None:
    result = _run(
        """
        import json, os
        from hdagap_bringup.scheduling import apply_process_scheduling, thread_policies
        applied = [apply_process_scheduling("batch")]
        after_batch = sorted(set(thread_policies().values()))
        applied.append(apply_process_scheduling("normal"))
        after_normal = sorted(set(thread_policies().values()))
        print(json.dumps({"applied": applied, "batch": after_batch, "normal": after_normal}))
        """
    )
    assert result == {
        "applied": [True, True],
        "batch": [os.SCHED_BATCH],
        "normal": [os.SCHED_BATCH],
    }


def test_an_unknown_policy_or_affinity_is_refused_before_anything_changes() -> None:
    with pytest.raises(ValueError, match="realtime"):
        apply_process_scheduling("realtime")
    with pytest.raises(ValueError, match="gpu"):
        apply_process_affinity("gpu")
    with pytest.raises(graph.ParameterError, match="scheduling"):
        graph.check_node("planner", {**graph.default_parameters("planner"), "scheduling": "fast"})
    with pytest.raises(graph.ParameterError, match="cpu_affinity"):
        graph.check_node("safety", {**graph.default_parameters("safety"), "cpu_affinity": "0"})


@pytest.mark.parametrize(
    ("available", "control", "planning"),
    [
        ({0, 1}, {1}, {0}),
        (set(range(8)), {7}, set(range(7))),
        ({2, 5}, {5}, {2}),  # a process started on some CPUs only (taskset)
        ({3}, {3}, {3}),  # one CPU: nothing to separate
    ],
)
def test_the_control_path_gets_the_last_cpu_and_planning_the_others(
    available: set[int], control: set[int], planning: set[int]
) -> None:
    assert affinity_cpus("control", available) == control
    assert affinity_cpus("planning", available) == planning
    assert affinity_cpus("any", available) == available
    with pytest.raises(ValueError, match="no CPU"):
        affinity_cpus("control", set())


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_every_thread_is_pinned_and_later_threads_inherit_it() -> None:
    result = _run(
        """
        import json, os, threading
        from hdagap_bringup.scheduling import apply_process_affinity, thread_affinities
        stop = threading.Event()
        before = threading.Thread(target=stop.wait)
        before.start()
        available = sorted(os.sched_getaffinity(0))
        cpus = apply_process_affinity("planning")
        later = threading.Thread(target=stop.wait)
        later.start()
        seen = sorted({tuple(sorted(c)) for c in thread_affinities().values()})
        stop.set()
        print(json.dumps({"available": available, "cpus": sorted(cpus), "seen": seen}))
        """
    )
    assert result["cpus"] == result["available"][:-1]
    assert result["seen"] == [result["cpus"]]  # main thread, one before, one after


def test_planning_runs_idle_on_cpus_of_its_own_by_default() -> None:
    defaults = {
        node: (params.get("scheduling"), params.get("cpu_affinity"))
        for node in graph.NODES
        for params in [graph.default_parameters(node)]
    }
    assert defaults == {
        "sim": ("normal", "control"),
        "tracking": ("normal", "control"),
        "uncertainty": ("idle", "planning"),
        "planner": ("idle", "planning"),
        "safety": ("normal", "control"),
        "recorder": (None, None),
    }
    assert {p for p, _ in defaults.values()} - {None} <= set(SCHEDULING_POLICIES)
    assert {a for _, a in defaults.values()} - {None} <= set(CPU_AFFINITIES)


def test_a_node_process_applies_its_scheduling_parameter(ros_env: dict[str, str]) -> None:
    """The node process's start-up path (:func:`run_node`): parameters declared, then the
    policy on every thread, the participant's DDS threads included. The tracking node defaults
    to ``normal``; creating the node leaves the process as it was (run_node applies the policy)."""
    result = _run(
        """
        import json, os
        import rclpy
        from hdagap_bringup.graph import default_parameters
        from hdagap_bringup.node_runtime import GraphNode, run_node
        from hdagap_bringup.scheduling import thread_affinities, thread_policies

        seen = {
            "before": sorted(set(thread_policies().values())),
            "available": sorted(os.sched_getaffinity(0)),
        }

        class Probe(GraphNode):
            def __init__(self):
                super().__init__("tracking", default_parameters("tracking"))
                seen["at_creation"] = sorted(set(thread_policies().values()))

            def poll(self):
                if self.exit_code is None:
                    seen["threads"] = len(thread_policies())
                    seen["running"] = sorted(set(thread_policies().values()))
                    seen["cpus"] = sorted({tuple(sorted(c)) for c in thread_affinities().values()})
                    self.exit_code = 0

        code = run_node(Probe, ["probe", "--ros-args", "-p", "scheduling:=idle"])
        print(json.dumps({"code": code, **seen, "idle": os.SCHED_IDLE}))
        """,
        env=ros_env,
    )
    assert result["code"] == 0
    assert result["at_creation"] == result["before"]
    assert result["threads"] > 1  # the participant's threads exist by then
    assert result["running"] == [result["idle"]]
    # The tracking node's default: the control path's CPU, the last one.
    available = result["available"]
    assert result["cpus"] == [[available[-1]]]
