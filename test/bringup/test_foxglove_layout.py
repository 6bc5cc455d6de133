"""The Foxglove layout in foxglove/: a well-formed layout that shows only topics the graph has."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from hdagap_bringup.ros_types import message_class
from hdagap_msgs_py.topics import TF, TOPICS_BY_NAME

LAYOUT = Path(__file__).resolve().parents[2] / "foxglove" / "hdagap-layout.json"


@pytest.fixture(scope="module")
def layout() -> dict[str, Any]:
    return json.loads(LAYOUT.read_text())


def leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert node["direction"] in ("row", "column")
    return leaves(node["first"]) + leaves(node["second"])


def test_every_panel_is_placed_once(layout: dict[str, Any]) -> None:
    assert set(layout) >= {"configById", "globalVariables", "userNodes", "playbackConfig"}
    placed = leaves(layout["layout"])
    assert len(placed) == len(set(placed)) and set(placed) == set(layout["configById"])
    kinds = {panel.split("!")[0] for panel in placed}
    assert kinds == {"3D", "Plot"}


def test_the_3d_view_shows_graph_topics_in_graph_frames(layout: dict[str, Any]) -> None:
    (scene,) = [c for p, c in layout["configById"].items() if p.startswith("3D!")]
    assert set(scene["topics"]) <= set(TOPICS_BY_NAME)
    visible = {t for t, c in scene["topics"].items() if c["visible"]}
    assert {"/scan", "/hdagap/tracks", "/hdagap/markers", "/hdagap/plan"} <= visible
    # The recorder's /tf has map -> odom -> base_link -> base_scan.
    assert scene["followTf"] == "base_link" and scene["layers"]["grid"]["frameId"] == "odom"
    assert scene["publish"]["poseTopic"] in TOPICS_BY_NAME
    assert TF not in TOPICS_BY_NAME  # written by the recorder, not a graph topic: not listed


def field_type(type_name: str, path: list[str]) -> str:
    """The ROS type of ``a.b.c`` in a message type (fails on a name the type does not have)."""
    cls = message_class(type_name)
    for name in path:
        fields = cls.get_fields_and_field_types()
        assert name in fields, f"{cls.__name__} has no field {name!r}"
        kind = fields[name]
        if "/" not in kind:
            return kind
        cls = message_class(kind.replace("/", "/msg/", 1) if "/msg/" not in kind else kind)
    return cls.__name__


def test_plots_plot_numeric_fields_of_graph_topics(layout: dict[str, Any]) -> None:
    plotted = []
    for panel, config in layout["configById"].items():
        if not panel.startswith("Plot!"):
            continue
        for path in config["paths"]:
            topic, *fields = path["value"].split(".")
            assert topic in TOPICS_BY_NAME, topic
            kind = field_type(TOPICS_BY_NAME[topic].type_name, fields)
            assert kind in ("double", "float"), path["value"]
            plotted.append(path["value"])
    assert "/cmd_vel.linear.x" in plotted and "/hdagap/clearance.data" in plotted
