"""CPU scheduling of a node process: the control path ahead of planning on a shared CPU.

The scan -> ``/cmd_vel`` path runs through the simulator (or the robot's drivers), the tracking
node and the safety node. The uncertainty node and the planner wake on the same track table as
the safety node, and on a machine with few cores they take the cores the safety node needs right
then. On the 2-core machine of the graph benchmark the scan -> ``/cmd_vel`` latency without
those two nodes in the graph was about half of what it was with them.

Each node's ``scheduling`` parameter sets the Linux scheduling policy of all its threads at
start-up (the DDS threads already exist then; threads started later inherit the policy):

* ``normal``: ``SCHED_OTHER``, the default time sharing (left as it is);
* ``batch``: ``SCHED_BATCH``, time sharing without preempting others on wake-up;
* ``idle``: ``SCHED_IDLE``, runs when no ``normal`` or ``batch`` thread wants the core. The
  uncertainty node and the planner default to it: the safety node never waits for them, and
  on a machine kept busy by other work they slow down instead (their plans then go stale and
  the safety node brakes, :mod:`hdagap_safety.staleness`).

Each node's ``cpu_affinity`` parameter keeps the two paths on separate cores:

* ``control`` (the simulator, tracking, safety): the last CPU the process may use. The scan,
  the track table and the command pass from one of these processes to the next, one at a time,
  so one core serves them, and it then holds their code and data in its caches: run cold,
  after the planner has had the core, the same Python call took several times longer;
* ``planning`` (uncertainty, planner): the other CPUs;
* ``any``: left as it is (also what both sets become with a single CPU).

On the 2-core machine the control path then measured p50 2.8-3.9 ms against 4.5-5.0 ms in
alternating lockstep runs. On a machine kept busy by other work a pinned process cannot move
to a free core: set ``cpu_affinity: any`` there.

Lowering a process's priority and narrowing its CPUs need no privileges. On a system without
these calls (not Linux) the request is not applied and the caller says so.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TypeVar

from hdagap_msgs_py.validation import Bound, one_of

T = TypeVar("T")

SCHEDULING_POLICIES = ("normal", "batch", "idle")
"""Values of a node's ``scheduling`` parameter."""

CPU_AFFINITIES = ("control", "planning", "any")
"""Values of a node's ``cpu_affinity`` parameter."""

PARAMETER_BOUNDS: dict[str, Bound] = {
    "scheduling": one_of(*SCHEDULING_POLICIES),
    "cpu_affinity": one_of(*CPU_AFFINITIES),
}
"""What each of the two parameters must be (the node's checks and the functions below)."""


def _per_thread(call: Callable[[int], T], pid: int | None = None) -> dict[int, T]:
    """``call(tid)`` for every thread of a process (default: this one), by thread id; threads
    that end meanwhile are left out."""
    results = {}
    for tid in map(int, os.listdir(f"/proc/{'self' if pid is None else pid}/task")):
        try:
            results[tid] = call(tid)
        except ProcessLookupError:
            continue
    return results


def _check(name: str, value: str) -> None:
    bound = PARAMETER_BOUNDS[name]
    if not bound.holds(value):
        raise ValueError(f"{name} must be {bound.description}, got {value!r}")


def _policy_number(policy: str) -> int | None:
    """The ``os.SCHED_*`` constant of a policy name, ``None`` where the system has none."""
    name = {"normal": "SCHED_OTHER", "batch": "SCHED_BATCH", "idle": "SCHED_IDLE"}[policy]
    return getattr(os, name, None)


def apply_process_scheduling(policy: str) -> bool:
    """Put every thread of this process under ``policy`` (one of :data:`SCHEDULING_POLICIES`).

    ``normal`` leaves the process as it is.

    Returns:
        Whether the policy is in force: ``False`` where the system does not support it.

    Raises:
        ValueError: ``policy`` is not one of :data:`SCHEDULING_POLICIES`.
    """
    _check("scheduling", policy)
    if policy == "normal":
        return True
    number = _policy_number(policy)
    if (
        number is None
        or not hasattr(os, "sched_setscheduler")
        or not os.path.isdir("/proc/self/task")
    ):
        return False
    _per_thread(lambda tid: os.sched_setscheduler(tid, number, os.sched_param(0)))
    return True


def affinity_cpus(affinity: str, available: set[int]) -> set[int]:
    """The CPUs of an affinity (one of :data:`CPU_AFFINITIES`) among the ``available`` ones.

    ``control`` is the highest available CPU, ``planning`` the others; with one CPU (or
    ``any``) both are all of them.

    Raises:
        ValueError: ``affinity`` is not one of :data:`CPU_AFFINITIES`, or nothing is available.
    """
    _check("cpu_affinity", affinity)
    if not available:
        raise ValueError("no CPU available")
    if affinity == "any" or len(available) == 1:
        return set(available)
    control = max(available)
    return {control} if affinity == "control" else set(available) - {control}


def apply_process_affinity(affinity: str) -> set[int] | None:
    """Keep every thread of this process on the CPUs of ``affinity`` (see :func:`affinity_cpus`;
    the available CPUs are this thread's current ones).

    Returns:
        The CPUs now used, or ``None`` where the system cannot pin threads.

    Raises:
        ValueError: ``affinity`` is not one of :data:`CPU_AFFINITIES`.
    """
    _check("cpu_affinity", affinity)
    if not hasattr(os, "sched_setaffinity") or not os.path.isdir("/proc/self/task"):
        return None
    cpus = affinity_cpus(affinity, os.sched_getaffinity(0))
    if affinity != "any":
        _per_thread(lambda tid: os.sched_setaffinity(tid, cpus))
    return cpus


def thread_affinities(pid: int | None = None) -> dict[int, set[int]]:
    """The CPUs each thread of a process (default: this one) may run on, from ``/proc``."""
    return _per_thread(os.sched_getaffinity, pid)


def thread_policies(pid: int | None = None) -> dict[int, int]:
    """The scheduling policy (an ``os.SCHED_*`` number) of each thread of a process (default:
    this one), from ``/proc``."""
    return _per_thread(os.sched_getscheduler, pid)
