"""Failure classification from the last seconds of an episode (synthetic, hand-built windows)."""

from __future__ import annotations

import numpy as np
import pytest

from hdagap_bringup.failures import (
    ClassifierParams,
    FailureWindow,
    StepRecord,
    format_people_hit,
    people_hit,
)
from hdagap_msgs_py.types import RobotState

PARAMS = ClassifierParams(dt_s=0.1, sensor_range_m=0.2, agent_radius_m=0.05, v_max_mps=0.02)


def _window(
    robot_vel: tuple[float, float],
    agents_start: list[tuple[float, float]],
    agents_vel: list[tuple[float, float]],
    *,
    tracked: list[bool] | None = None,
    track_offset_m: float = 0.0,
    steps: int = 30,
) -> FailureWindow:
    """A robot heading along its velocity (or +x at rest) and constant-velocity agents; agent j
    has an exact track (shifted by ``track_offset_m`` in y) when ``tracked[j]``."""
    window = FailureWindow(PARAMS)
    start = np.array(agents_start, float)
    vel = np.array(agents_vel, float)
    tracked = tracked if tracked is not None else [True] * len(start)
    yaw = float(np.arctan2(robot_vel[1], robot_vel[0])) if any(robot_vel) else 0.0
    for k in range(steps):
        t = k * PARAMS.dt_s
        robot = RobotState(robot_vel[0] * t, robot_vel[1] * t, yaw, *robot_vel, stamp_s=t)
        xy = start + t * vel
        tracks = xy[np.array(tracked, bool)] + np.array([0.0, track_offset_m])
        window.add(StepRecord(robot, xy, vel, np.arange(len(xy)), tracks.reshape(-1, 2)))
    return window


def test_success_has_no_failure_mode() -> None:
    assert _window((0.02, 0.0), [(0.1, 0.1)], [(0.0, 0.0)]).classify("success") is None


def test_untracked_hit_agent_is_a_tracking_miss() -> None:
    # Head-on at 0.02 m/s closing each: centre distance 0.17 -> 0.05 over 3 s.
    head_on = ([(0.17, 0.0)], [(-0.02, 0.0)])
    assert _window((0.02, 0.0), *head_on, tracked=[False]).classify("collision") == "tracking_miss"
    assert _window((0.02, 0.0), *head_on, tracked=[True]).classify("collision") == "other"


def test_one_track_between_two_agents_stands_for_the_nearer_one_only() -> None:
    # Agent 1 overlaps agent 0 (centres 0.02 m apart) and is hit; the single track sits on agent 0.
    agents = [(0.19, 0.0), (0.17, 0.0)]
    vel = [(-0.02, 0.0), (-0.02, 0.0)]
    mode = _window((0.02, 0.0), agents, vel, tracked=[True, False]).classify("collision")
    assert mode == "tracking_miss"


def test_agents_closing_from_opposite_sides_are_a_converging_trap() -> None:
    agents = [(0.0, 0.12), (0.0, -0.12)]
    vel = [(0.0, -0.025), (0.0, 0.025)]
    assert _window((0.0, 0.0), agents, vel).classify("collision") == "converging_trap"


def test_faster_agent_from_behind_is_an_overtaking_agent() -> None:
    # Robot at full speed along +x, an agent 0.08 m behind at 0.03 m/s.
    mode = _window((0.02, 0.0), [(-0.08, 0.0)], [(0.03, 0.0)]).classify("collision")
    assert mode == "overtaking_agent"
    # The same geometry ahead of the robot, closing head-on, is not overtaking.
    assert _window((0.02, 0.0), [(0.12, 0.0)], [(-0.02, 0.0)]).classify("collision") == "other"


@pytest.mark.parametrize(
    ("robot_vel", "agents", "expected"),
    [
        ((0.0, 0.0), [(0.1, 0.0)], "blocked"),  # standing next to an agent
        ((0.0, 0.0), [(0.5, 0.0)], "other"),  # standing in free space: not the crowd's doing
        ((0.02, 0.0), [(0.1, 0.0)], "other"),  # moving at full speed
    ],
)
def test_timeouts(robot_vel: tuple[float, float], agents: list, expected: str) -> None:
    window = _window(robot_vel, agents, [(robot_vel[0], 0.0)])
    assert window.classify("timeout") == expected


def test_a_collision_names_the_agent_it_hit() -> None:
    # Agent 1 is hit head-on; agent 0 passes well to the side.
    window = _window((0.02, 0.0), [(0.0, 0.15), (0.17, 0.0)], [(0.0, 0.0), (-0.02, 0.0)])
    assert window.hit_agent_id("collision") == 1
    assert window.hit_agent_id("success") is None and window.hit_agent_id("timeout") is None
    assert FailureWindow(PARAMS).hit_agent_id("collision") is None


def test_people_hit_counts_collisions_per_recorded_person() -> None:
    def episode(outcome: str, person: int | None, start: float | None = 100.0) -> dict:
        return {"outcome": outcome, "hit_agent_id": person, "recording_start_s": start}

    records = [
        episode("collision", 281),
        episode("success", None),
        episode("collision", 189),
        episode("collision", 281),
        episode("timeout", None),
        episode("collision", 47),
    ]
    assert people_hit(records) == {"281": 2, "47": 1, "189": 1}
    assert format_people_hit(people_hit(records)) == "281 (2), 47, 189"
    assert people_hit([episode("success", None)]) == {}
    assert format_people_hit({}) == "none"
    # A random crowd's agent ids are per episode, and old reports lack the fields.
    assert people_hit([episode("collision", 3, start=None)]) is None
    assert people_hit([{"outcome": "collision"}]) is None
    assert people_hit([]) is None
