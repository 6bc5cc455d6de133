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

Lowering a process's priority needs no privileges. On a system without these policies (not
Linux) the request is not applied and the caller says so.
"""

from __future__ import annotations

import os

SCHEDULING_POLICIES = ("normal", "batch", "idle")
"""Values of a node's ``scheduling`` parameter."""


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
    if policy not in SCHEDULING_POLICIES:
        raise ValueError(
            f"scheduling must be one of {', '.join(SCHEDULING_POLICIES)}, got {policy!r}"
        )
    if policy == "normal":
        return True
    number = _policy_number(policy)
    if (
        number is None
        or not hasattr(os, "sched_setscheduler")
        or not os.path.isdir("/proc/self/task")
    ):
        return False
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setscheduler(int(tid), number, os.sched_param(0))
        except ProcessLookupError:  # the thread ended meanwhile
            continue
    return True


def thread_policies(pid: int | None = None) -> dict[int, int]:
    """The scheduling policy (an ``os.SCHED_*`` number) of each thread of a process (default:
    this one), from ``/proc``."""
    root = f"/proc/{'self' if pid is None else pid}/task"
    policies = {}
    for tid in os.listdir(root):
        try:
            policies[int(tid)] = os.sched_getscheduler(int(tid))
        except ProcessLookupError:
            continue
    return policies
