"""The node graph as data: its nodes, their ROS parameters, and the parameter files (pure).

Every node's parameters are flat ROS parameter names (``detector.agent_radius_m``,
``planner.gap.min_width_m``, ``scenario.n_agents``, ...) that mirror the dataclasses of the pure
cores one to one, so a standard ROS 2 parameter file (``node: ros__parameters: ...``, nested keys
for the dots) configures them and the orchestrator resolves, validates and records exactly what
each node runs. The defaults are those of the in-process stack on a scenario
(:meth:`~hdagap_bringup.stack.StackParams.for_scenario`); the nodes declare them with these
defaults, so a node started on its own gets the paper's configuration.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from hdagap_bringup.scheduling import PARAMETER_BOUNDS
from hdagap_bringup.stack import StackParams
from hdagap_msgs_py.kinematics import RobotLimits, RobotModel, make_robot_model
from hdagap_msgs_py.topics import (
    CMD_VEL,
    GOAL_POSE,
    ODOM,
    PLAN,
    READERS_MATCHED_TOPIC,
    SAFE_DISTANCES,
    SCAN,
    TOPICS,
    TRACKS,
)
from hdagap_msgs_py.validation import InvalidParametersError
from hdagap_planner.planner import PlannerParams
from hdagap_planner.schedule import ScheduleParams
from hdagap_safety.reference import ReferenceParams
from hdagap_safety.ssa import SSAParams
from hdagap_safety.staleness import StalenessParams
from hdagap_sim.scenarios import Scenario, get_scenario
from hdagap_tracking.detection import DetectorParams
from hdagap_tracking.tracker import TrackerParams
from hdagap_tracking.uncertainty import UncertaintyParams

DEFAULT_SCENARIO = "paper-20"

PLANNER_DONE_TOPIC = "/hdagap/lockstep/planner_done"
"""Lockstep only (``rosgraph_msgs/Clock``): the planner has handled the tracks of this time, and
published the plan it started from them, if any. Not part of the recorded contract."""

STAMPED_CMD_TOPIC = "/hdagap/cmd_vel_stamped"
"""Simulation only (``geometry_msgs/TwistStamped``): each ``/cmd_vel`` again, stamped with the
time of the tracks it answers (``Twist`` has no stamp), so that the simulator knows which step a
command belongs to: the lockstep answer, and the scan-to-command latency. Not recorded.

Lockstep protocol: the simulator publishes step ``T`` and waits for both answers stamped ``T``;
without them after ``lockstep_retry_s`` it publishes the same step again (a message lost while
discovery completes under load). The nodes recognise a step they have already handled by its
stamp and send their answer again instead of handling it twice."""

STATS_TOPIC = "/hdagap/stats"
"""Every node, every :data:`~hdagap_bringup.node_runtime.STATS_PERIOD_S` (``std_msgs/String``,
JSON from :func:`~hdagap_bringup.node_runtime.live_statistics`): its compute times and counters
so far, for the live status line. Not part of the recorded contract."""

Value = bool | int | float | str | list[float] | list[int] | list[str] | None
FlatParams = dict[str, Value]


@dataclass(frozen=True)
class NodeSpec:
    """One process of the graph.

    Attributes:
        name: the ROS node name (and the key of its section in a parameter file).
        module: what ``python -m`` runs.
        summary: what it does, for ``--help`` and error messages.
    """

    name: str
    module: str
    summary: str


NODES: dict[str, NodeSpec] = {
    spec.name: spec
    for spec in (
        NodeSpec(
            "sim", "hdagap_sim.node", "crowd world: /scan /odom /clock /goal_pose ground truth"
        ),
        NodeSpec("tracking", "hdagap_tracking.node", "/scan + /odom -> /hdagap/tracks"),
        NodeSpec(
            "uncertainty",
            "hdagap_tracking.uncertainty_node",
            "/hdagap/tracks -> /hdagap/safe_distances",
        ),
        NodeSpec("planner", "hdagap_planner.node", "DAGap + CFS -> /hdagap/plan"),
        NodeSpec("safety", "hdagap_safety.node", "plan tracking + SSA -> /cmd_vel"),
        NodeSpec("recorder", "hdagap_bringup.recorder", "every topic -> MCAP"),
    )
}

STACK_NODES = ("tracking", "uncertainty", "planner", "safety")
"""The navigation stack proper: what runs on a robot or against a replay."""

SUBSCRIPTIONS: dict[str, tuple[str, ...]] = {
    "sim": (CMD_VEL,),
    "tracking": (SCAN, ODOM),
    "uncertainty": (TRACKS,),
    "planner": (TRACKS, SAFE_DISTANCES, ODOM, GOAL_POSE),
    "safety": (PLAN, TRACKS, ODOM, GOAL_POSE),
    "recorder": tuple(t.name for t in TOPICS),
}
"""The contract topics each node subscribes to: a node whose subscriptions all show up in the
graph has finished starting (they are created in its constructor)."""

PUBLICATIONS: dict[str, tuple[str, ...]] = {
    "tracking": (TRACKS,),
    "uncertainty": (SAFE_DISTANCES,),
    "planner": (PLAN,),
    "safety": (CMD_VEL,),
}
"""The contract topics each stack node always publishes (the planner's optional
``/hdagap/markers`` aside; the simulator knows its own writers)."""


def expected_writers(nodes: Iterable[str], own_topics: Iterable[str]) -> dict[str, int]:
    """How many writers each topic has once ``nodes`` are up (the writers of
    :data:`PUBLICATIONS`) beside the caller, which writes ``own_topics`` (one writer each)."""
    writers = dict.fromkeys(own_topics, 1)
    for name in nodes:
        for topic in PUBLICATIONS.get(name, ()):
            writers[topic] = writers.get(topic, 0) + 1
    return writers


def unmatched_readers(
    reports: Mapping[str, Mapping[str, int]],
    nodes: Iterable[str],
    own_topics: Iterable[str],
) -> list[str]:
    """The stack nodes' readers that have not matched every writer of their topics yet, as
    readable reasons to wait.

    Args:
        reports: per node, its last report on
            :data:`~hdagap_msgs_py.topics.READERS_MATCHED_TOPIC` (writers matched per topic read).
        nodes: the nodes that should be up; each brings the writers of :data:`PUBLICATIONS` and
            the readers of :data:`SUBSCRIPTIONS` (the recorder, which reads every topic, is
            checked by :func:`unmatched_writers`).
        own_topics: the topics the caller itself writes (one writer each).

    Returns:
        One reason per node without a report or per topic a node reads from fewer writers than
        there are (more is fine: e.g. the orchestrator's own ``/cmd_vel``); empty when nothing is
        missing.
    """
    nodes = tuple(nodes)
    writers = expected_writers(nodes, own_topics)
    missing = []
    for name in nodes:
        if name == "recorder" or name not in SUBSCRIPTIONS:
            continue
        report = reports.get(name)
        if report is None:
            missing.append(f"{name}'s report on {READERS_MATCHED_TOPIC}")
            continue
        missing.extend(
            f"{name} has matched {report.get(topic, 0)} of {writers[topic]} writer(s) of {topic}"
            for topic in SUBSCRIPTIONS[name]
            if report.get(topic, 0) < writers.get(topic, 0)
        )
    return missing


def unmatched_writers(
    recorder_matched: Mapping[str, int] | None,
    nodes: Iterable[str],
    own_topics: Iterable[str],
) -> list[str]:
    """The writers the recorder has not matched yet, as readable reasons to wait.

    Args:
        recorder_matched: the recorder's last report on
            :data:`~hdagap_msgs_py.topics.READERS_MATCHED_TOPIC` (writers matched per recorded
            topic), ``None`` before the first.
        nodes: the nodes that should be up; each brings the writers of :data:`PUBLICATIONS`.
        own_topics: the topics the caller itself writes (one writer each).

    Returns:
        One reason per topic the recorder records with fewer writers matched than expected
        (more is fine: e.g. the orchestrator's own ``/cmd_vel``); empty when nothing is missing.
    """
    if recorder_matched is None:
        return [f"the recorder's report on {READERS_MATCHED_TOPIC}"]
    writers = expected_writers(nodes, own_topics)
    return [
        f"{n - recorder_matched[topic]} writer(s) of {topic} not matched by the recorder"
        for topic, n in writers.items()
        if topic in recorder_matched and recorder_matched[topic] < n
    ]


class ParameterError(ValueError):
    """A parameter is unknown, of the wrong type, or out of range.

    Attributes:
        node: the node it belongs to (``bringup`` for the command line and parameter files).
        name: the parameter (or command-line flag) at fault; ``*`` for the node as a whole.
        problem: what is wrong with it.
        source: the parameter file that set it, if one did.
    """

    def __init__(self, node: str, name: str, problem: str, source: Path | None = None) -> None:
        where = f" (in {source})" if source is not None else ""
        if node == "bringup":  # a command-line flag, or a parameter file as a whole
            what = name
        elif name == "*":
            what = f"node {node!r}"
        else:
            what = f"parameter {name!r} of node {node!r}"
        super().__init__(f"{what}{where}: {problem}")
        self.node = node
        self.name = name
        self.problem = problem
        self.source = source

    def with_source(self, source: Path) -> ParameterError:
        """The same error, saying which parameter file it comes from."""
        return ParameterError(self.node, self.name, self.problem, source)


# --- dataclasses <-> flat parameters ----------------------------------------------------------


def flatten(obj: Any, prefix: str = "") -> FlatParams:
    """A (nested) dataclass instance as flat dotted parameter names; tuples become lists."""
    flat: FlatParams = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            flat.update(flatten(value, f"{name}."))
        elif isinstance(value, tuple):
            flat[name] = list(value)
        else:
            flat[name] = value
    return flat


def rebuild(default: Any, flat: Mapping[str, Value], node: str, prefix: str = "") -> Any:
    """The dataclass ``default`` with the values of ``flat`` (its keys under ``prefix``).

    Raises:
        ParameterError: the dataclass rejects the values (its ``__post_init__`` checks).
    """
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(default):
        current = getattr(default, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(current):
            changes[f.name] = rebuild(current, flat, node, f"{name}.")
        elif name in flat:
            value = flat[name]
            changes[f.name] = tuple(value) if isinstance(value, list) else value
    try:
        return dataclasses.replace(default, **changes)
    except InvalidParametersError as err:
        raise invalid_parameter(node, err, prefix) from None
    except (ValueError, TypeError) as err:
        raise ParameterError(node, f"{prefix}*" if prefix else "*", str(err)) from None


def invalid_parameter(node: str, err: InvalidParametersError, prefix: str = "") -> ParameterError:
    """A dataclass' range error as the error of its first bad parameter (the others listed)."""
    (first, problem), *others = err.problems.items()
    if others:
        problem += "; also " + "; ".join(f"{prefix}{name} {p}" for name, p in others)
    return ParameterError(node, f"{prefix}{first}", problem)


def coerce(node: str, name: str, value: Any, default: Value) -> Value:
    """``value`` as the type of ``default`` (an int serves for a float, a list for a tuple).

    Raises:
        ParameterError: the types do not fit.
    """

    def bad() -> ParameterError:
        kind = type(default).__name__ if default is not None else "a list of numbers"
        return ParameterError(node, name, f"expected {kind}, got {value!r}")

    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad()
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad()
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad()
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise bad()
        return value
    if isinstance(default, list) or default is None:
        if value is None and default is None:
            return None
        if not isinstance(value, list | tuple) or not value:
            raise bad()
        items = list(value)
        if default and isinstance(default[0], str):
            if not all(isinstance(v, str) for v in items):
                raise bad()
            return items
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in items):
            raise bad()
        return [float(v) for v in items]
    raise bad()


def number(flat: Mapping[str, Value], name: str, node: str = "") -> float:
    """A numeric parameter as a float.

    Raises:
        ParameterError: it is not a number.
    """
    value = flat[name]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParameterError(node, name, f"expected a number, got {value!r}")
    return float(value)


def integer(flat: Mapping[str, Value], name: str, node: str = "") -> int:
    """An integer parameter.

    Raises:
        ParameterError: it is not an integer.
    """
    value = flat[name]
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParameterError(node, name, f"expected an integer, got {value!r}")
    return value


# --- the nodes' parameters ---------------------------------------------------------------------

SIM_RUNTIME: FlatParams = {
    "seed": 0,
    "lockstep": False,
    "real_time_factor": 1.0,
    "result_file": "",
    "wait_for_nodes": "",
    "wait_for_planner": True,
    "startup_timeout_s": 120.0,
    "settle_s": 0.5,
    "lockstep_retry_s": 1.0,
    "lockstep_timeout_s": 30.0,
    "cmd_timeout_s": 0.5,
    "classify_timeout_s": 3.0,
    "publish_ground_truth": True,
    "scheduling": "normal",
    "cpu_affinity": "control",
}
"""Simulator runtime: ``wait_for_nodes`` is a comma-separated list of node names that must be
up before the first step; ``real_time_factor`` paces the steps unless ``lockstep``;
``classify_timeout_s`` bounds the wait for the tracks' history after a failed episode."""

GOAL_PARAMS: FlatParams = {"goal_source": "topic", "goal_x_m": 0.0, "goal_y_m": 0.0}
"""``goal_source``: ``topic`` (``/goal_pose``, latched) or ``parameter`` (``goal_x_m``,
``goal_y_m`` in ``odom``; a later ``/goal_pose`` still replaces it)."""

TRACKING_RUNTIME: FlatParams = {
    "odom_wait_s": 0.05,
    "stats_file": "",
    "scheduling": "normal",
    "cpu_affinity": "control",
}
UNCERTAINTY_RUNTIME: FlatParams = {
    "stats_file": "",
    "scheduling": "idle",
    "cpu_affinity": "planning",
}
PLANNER_RUNTIME: FlatParams = {
    "lockstep": False,
    "publish_markers": True,
    "odom_wait_s": 0.05,
    "stats_file": "",
    "scheduling": "idle",
    "cpu_affinity": "planning",
    **GOAL_PARAMS,
}
"""``scheduling`` and ``cpu_affinity`` (the simulator and every stack node): the Linux
scheduling policy of the process, ``normal``, ``batch`` or ``idle``, and the CPUs it runs on,
``control``, ``planning`` or ``any`` (:mod:`hdagap_bringup.scheduling`). The uncertainty node
and the planner default to ``idle`` on the ``planning`` CPUs, so that they never hold up the
scan -> ``/cmd_vel`` path, which keeps a core of its own."""
SAFETY_RUNTIME: FlatParams = {
    "publish_stamped_cmd": False,
    "use_ssa": True,
    "control_period_s": 0.1,
    "odom_wait_s": 0.05,
    "stats_file": "",
    "scheduling": "normal",
    "cpu_affinity": "control",
    **GOAL_PARAMS,
}
"""``control_period_s`` is the step SSA assumes between two commands. The ``staleness.*``
timeouts (:class:`~hdagap_safety.staleness.StalenessParams`, node clock) decide when the plan,
the odometry or the tracks are too old to steer by."""

_ROBOT_FIELDS = ("robot_model", "v_max_mps", "accel_max_mps2", "yaw_rate_max_radps", "v_min_mps")


def node_parameters(scenario: Scenario, stack: StackParams, node: str) -> FlatParams:
    """The full parameter set of one node for a scenario and stack configuration.

    Raises:
        KeyError: ``node`` is not a node of the graph with parameters.
    """
    if node == "sim":
        return {**flatten(scenario, "scenario."), **SIM_RUNTIME}
    if node == "tracking":
        return {
            **flatten(stack.detector, "detector."),
            **flatten(stack.tracker, "tracker."),
            **TRACKING_RUNTIME,
        }
    if node == "uncertainty":
        return {**flatten(stack.uncertainty, "uncertainty."), **UNCERTAINTY_RUNTIME}
    if node == "planner":
        return {
            **flatten(stack.planner, "planner."),
            **flatten(stack.schedule, "schedule."),
            **PLANNER_RUNTIME,
        }
    if node == "safety":
        return {
            **{f"robot.{k}": getattr(scenario, k) for k in _ROBOT_FIELDS},
            **flatten(stack.reference, "reference."),
            **flatten(stack.ssa, "ssa."),
            **flatten(stack.staleness, "staleness."),
            "goal_tolerance_m": stack.goal_tolerance_m,
            **SAFETY_RUNTIME,
            "use_ssa": stack.uses_ssa,
            "control_period_s": scenario.dt_s,
        }
    if node == "recorder":
        return {}
    raise KeyError(f"unknown node {node!r}; nodes: {', '.join(NODES)}")


def default_parameters(node: str) -> FlatParams:
    """A node's defaults: the stack on the default scenario (what a node alone starts with)."""
    scenario = get_scenario(DEFAULT_SCENARIO)
    return node_parameters(scenario, StackParams.for_scenario(scenario), node)


def scenario_of(flat: Mapping[str, Value], node: str = "sim") -> Scenario:
    """The simulator's scenario from its ``scenario.*`` parameters."""
    return rebuild(get_scenario(DEFAULT_SCENARIO), flat, node, "scenario.")


def tracking_params(flat: Mapping[str, Value]) -> tuple[DetectorParams, TrackerParams]:
    d = StackParams.for_scenario(get_scenario(DEFAULT_SCENARIO))
    return (
        rebuild(d.detector, flat, "tracking", "detector."),
        rebuild(d.tracker, flat, "tracking", "tracker."),
    )


def uncertainty_params(flat: Mapping[str, Value]) -> UncertaintyParams:
    d = StackParams.for_scenario(get_scenario(DEFAULT_SCENARIO))
    return rebuild(d.uncertainty, flat, "uncertainty", "uncertainty.")


def planner_params(flat: Mapping[str, Value]) -> tuple[PlannerParams, ScheduleParams]:
    d = StackParams.for_scenario(get_scenario(DEFAULT_SCENARIO))
    return (
        rebuild(d.planner, flat, "planner", "planner."),
        rebuild(d.schedule, flat, "planner", "schedule."),
    )


def safety_params(
    flat: Mapping[str, Value],
) -> tuple[RobotModel, ReferenceParams, SSAParams]:
    """The robot model and the safety layer's gains from the safety node's parameters."""
    d = StackParams.for_scenario(get_scenario(DEFAULT_SCENARIO))
    try:
        limits = RobotLimits(
            number(flat, "robot.v_max_mps", "safety"),
            number(flat, "robot.accel_max_mps2", "safety"),
            number(flat, "robot.yaw_rate_max_radps", "safety"),
            number(flat, "robot.v_min_mps", "safety"),
        )
    except InvalidParametersError as err:
        raise invalid_parameter("safety", err, "robot.") from None
    try:
        model = make_robot_model(str(flat["robot.robot_model"]), limits)
    except (ValueError, KeyError) as err:
        raise ParameterError("safety", "robot.robot_model", str(err)) from None
    return (
        model,
        rebuild(d.reference, flat, "safety", "reference."),
        rebuild(d.ssa, flat, "safety", "ssa."),
    )


def staleness_params(flat: Mapping[str, Value]) -> StalenessParams:
    """The safety node's staleness timeouts from its ``staleness.*`` parameters."""
    d = StackParams.for_scenario(get_scenario(DEFAULT_SCENARIO))
    return rebuild(d.staleness, flat, "safety", "staleness.")


def goal_of(flat: Mapping[str, Value], node: str) -> tuple[float, float] | None:
    """The goal a node starts with: from its parameters, or ``None`` to wait for ``/goal_pose``."""
    source = flat.get("goal_source", "topic")
    if source == "topic":
        return None
    if source != "parameter":
        raise ParameterError(node, "goal_source", f"must be 'topic' or 'parameter', got {source!r}")
    x, y = number(flat, "goal_x_m", node), number(flat, "goal_y_m", node)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ParameterError(node, "goal_x_m", f"the goal must be finite, got ({x}, {y})")
    return (x, y)


def check_node(node: str, flat: Mapping[str, Value]) -> None:
    """Build everything a node would build from its parameters.

    Raises:
        ParameterError: naming the first parameter (or group) that does not work.
    """
    for name, value in flat.items():
        values = value if isinstance(value, list) else [value]
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            raise ParameterError(node, name, f"must be finite, got {value}")
    if node == "sim":
        scenario_of(flat)
        for name in ("real_time_factor", "startup_timeout_s", "lockstep_retry_s"):
            if number(flat, name, node) <= 0:
                raise ParameterError(node, name, f"must be > 0, got {flat[name]}")
        for name in ("settle_s", "lockstep_timeout_s", "cmd_timeout_s", "classify_timeout_s"):
            if number(flat, name, node) < 0:
                raise ParameterError(node, name, f"must be >= 0, got {flat[name]}")
        if integer(flat, "seed", node) < 0:
            raise ParameterError(node, "seed", f"must be >= 0, got {flat['seed']}")
    elif node == "tracking":
        tracking_params(flat)
    elif node == "uncertainty":
        uncertainty_params(flat)
    elif node == "planner":
        planner_params(flat)
        goal_of(flat, node)
    elif node == "safety":
        safety_params(flat)
        staleness_params(flat)
        goal_of(flat, node)
        for name in ("control_period_s", "goal_tolerance_m"):
            if number(flat, name, node) <= 0:
                raise ParameterError(node, name, f"must be > 0, got {flat[name]}")
    if "odom_wait_s" in flat and number(flat, "odom_wait_s", node) < 0:
        raise ParameterError(node, "odom_wait_s", f"must be >= 0, got {flat['odom_wait_s']}")
    for name, bound in PARAMETER_BOUNDS.items():
        if name in flat and not bound.holds(flat[name]):
            raise ParameterError(node, name, f"must be {bound.description}, got {flat[name]!r}")


def check_graph(params: Mapping[str, Mapping[str, Value]], lockstep: bool) -> None:
    """Checks across nodes: what one node assumes of another.

    Raises:
        ParameterError: two nodes disagree, or lockstep cannot be deterministic.
    """
    planner = params.get("planner")
    uncertainty = params.get("uncertainty")
    safety = params.get("safety")
    if planner and uncertainty and planner["planner.dt_s"] != uncertainty["uncertainty.dt_s"]:
        raise ParameterError(
            "uncertainty", "uncertainty.dt_s", "must equal the planner's planner.dt_s"
        )
    if planner and safety and planner["planner.dt_s"] != safety["control_period_s"]:
        raise ParameterError("safety", "control_period_s", "must equal the planner's planner.dt_s")
    if lockstep and planner and integer(planner, "schedule.latency_steps", "planner") < 1:
        raise ParameterError(
            "planner",
            "schedule.latency_steps",
            "must be >= 1 in lockstep (the plan of a step must cross to the safety node)",
        )


# --- parameter files ---------------------------------------------------------------------------


def _nest(flat: Mapping[str, Value]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for name, value in flat.items():
        if value is None:
            continue  # "not set": the node keeps its default (None)
        *groups, leaf = name.split(".")
        level = nested
        for g in groups:
            level = level.setdefault(g, {})
        level[leaf] = value
    return nested


def _unnest(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(_unnest(value, f"{name}."))
        else:
            flat[name] = value
    return flat


class _Dumper(yaml.SafeDumper):
    """Block mappings, flow lists: ``field_x_m: [-0.95, 0.95]``."""


_Dumper.add_representer(
    list,
    lambda dumper, data: dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True),
)


def dump_parameters(params: Mapping[str, Mapping[str, Value]]) -> str:
    """A ROS 2 parameter file (YAML) with one section per node (nodes without any left out)."""
    document = {
        node: {"ros__parameters": _nest(flat)} for node, flat in params.items() if _nest(flat)
    }
    return yaml.dump(document, Dumper=_Dumper, sort_keys=False, default_flow_style=False)


PARAMS_DIR = Path(__file__).with_name("params")
"""The default parameter files shipped with the package, one per node (``params/<node>.yaml``)."""


def default_parameter_file(node: str) -> str:
    """The text of ``params/<node>.yaml``: the node's defaults as a ROS 2 parameter file."""
    header = (
        f"# Defaults of the {node!r} node ({NODES[node].summary}), the paper-20 configuration.\n"
        "# Copy, edit and pass with `python -m hdagap_bringup --params FILE` (or to the node with\n"
        "# `--ros-args --params-file FILE`).\n"
        "# Generated by hdagap_bringup.graph.default_parameter_file.\n"
    )
    return header + dump_parameters({node: default_parameters(node)})


def load_parameters(path: Path) -> dict[str, dict[str, Any]]:
    """Read a ROS 2 parameter file into ``{node: {flat name: value}}``.

    A ``/**`` section applies to every node; ``/name`` and ``name`` are the same node.

    Raises:
        ParameterError: the file cannot be read or is not a ROS 2 parameter file.
    """
    try:
        document = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ParameterError("bringup", "--params", f"cannot read {path}: {err}") from None
    if not isinstance(document, dict):
        raise ParameterError(
            "bringup", "--params", f"{path} does not map node names to 'ros__parameters'"
        )
    out: dict[str, dict[str, Any]] = {}
    for key, section in document.items():
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ParameterError(
                "bringup", "--params", f"{path}: section {key!r} has no 'ros__parameters'"
            )
        values = section["ros__parameters"] or {}
        if not isinstance(values, dict):
            raise ParameterError(
                "bringup",
                "--params",
                f"{path}: 'ros__parameters' of {key!r} must map parameter names to values, "
                f"got {values!r}",
            )
        node = "*" if key == "/**" else str(key).lstrip("/")
        out.setdefault(node, {}).update(_unnest(values))
    return out


ROS_BUILTIN_PARAMETERS = ("use_sim_time",)


def merge_parameters(
    base: Mapping[str, Mapping[str, Value]],
    overrides: Iterable[Mapping[str, Mapping[str, Any]]],
) -> dict[str, FlatParams]:
    """Apply parameter-file overrides onto resolved parameters, checking names and types.

    Raises:
        ParameterError: an override names an unknown node or parameter or has the wrong type.
    """
    merged = {node: dict(flat) for node, flat in base.items()}
    for document in overrides:
        for node, values in document.items():
            targets = list(merged) if node == "*" else [node]
            if node != "*" and node not in NODES:
                raise ParameterError(node, "*", f"no such node (nodes: {', '.join(NODES)})")
            for target in targets:
                if target not in merged:
                    continue  # a node this run does not start
                for name, value in values.items():
                    if name in ROS_BUILTIN_PARAMETERS:
                        if not isinstance(value, bool):
                            raise ParameterError(target, name, f"expected bool, got {value!r}")
                        merged[target][name] = value
                        continue
                    defaults = merged[target]
                    if name not in defaults:
                        if node == "*":
                            continue
                        raise ParameterError(target, name, "no such parameter")
                    merged[target][name] = coerce(target, name, value, defaults[name])
    return merged
