"""Markers: 95 % ellipses, velocity arrows, stable ids, deletion, and the MarkerArray codec."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import Marker, MarkerArray

from hdagap_msgs_py import codecs, markers
from hdagap_msgs_py.types import SafeDistances, empty_tracks


def cdr_round_trip(msg: Any) -> Any:
    return deserialize_message(serialize_message(msg), type(msg))


def tracks_with(ids: list[int]) -> np.ndarray:
    tracks = empty_tracks(len(ids))
    tracks["id"] = ids
    tracks["x"] = np.arange(len(ids), dtype=float) * 0.1
    tracks["y"] = -0.2
    tracks["vx"], tracks["vy"] = 0.01, -0.02
    tracks["radius"] = 0.05
    tracks["cov"] = np.diag([4e-4, 1e-4, 1e-4, 1e-4])
    return tracks


def rotated(angle_rad: float, variances: tuple[float, float]) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    rot = np.array([[c, -s], [s, c]])
    return rot @ np.diag(variances) @ rot.T


def test_ellipse_axes_of_a_known_covariance() -> None:
    # Sigmas 3 cm and 1 cm, major axis at 0.4 rad. For two degrees of freedom the 95 % quantile
    # has the closed form -2 ln(0.05), so the semi-axes are sigma * sqrt(-2 ln 0.05).
    (a, b), angle = markers.covariance_ellipse(rotated(0.4, (9e-4, 1e-4)))
    k = math.sqrt(-2.0 * math.log(0.05))
    assert math.isclose(a, 0.03 * k) and math.isclose(b, 0.01 * k)
    assert math.isclose(math.remainder(angle - 0.4, math.pi), 0.0, abs_tol=1e-9)


def test_ellipse_holds_95_percent_of_samples() -> None:
    cov = rotated(-1.1, (4e-4, 2.5e-5))
    (a, b), angle = markers.covariance_ellipse(cov)
    samples = np.random.default_rng(5).multivariate_normal(np.zeros(2), cov, size=40_000)
    c, s = math.cos(angle), math.sin(angle)
    u = samples @ np.array([c, s])
    v = samples @ np.array([-s, c])
    inside = np.mean((u / a) ** 2 + (v / b) ** 2 <= 1.0)
    assert abs(inside - 0.95) < 0.005


def test_tracks_get_disc_ellipse_and_velocity_arrow() -> None:
    tracks = tracks_with([7, 42])
    drawn = {m.key: m for m in markers.track_markers(tracks, velocity_horizon_s=3.0)}
    assert set(drawn) == {(ns, i) for ns in ("tracks", "track_covariance", "track_velocity")
                          for i in (7, 42)}  # fmt: skip
    arrow = drawn[("track_velocity", 42)]
    np.testing.assert_allclose(arrow.points_xy_m, [[0.1, -0.2], [0.13, -0.26]])
    assert drawn[("tracks", 7)].scale_m == (0.1, 0.1)
    k = math.sqrt(-2.0 * math.log(0.05))
    np.testing.assert_allclose(drawn[("track_covariance", 7)].scale_m, (0.04 * k, 0.02 * k))


def test_safe_distance_rings_have_the_safe_distance_as_radius() -> None:
    tracks = tracks_with([3, 4])
    safe = SafeDistances(0.0, 0.1, np.array([4, 9], np.uint32), np.array([[0.08, 0.1], [1, 1]]), 1)
    (ring,) = markers.safe_distance_markers(tracks, safe)  # track 9 has no track: no ring
    assert ring.key == ("safe_distance", 4)
    np.testing.assert_allclose(np.hypot(*(ring.points_xy_m - [0.1, -0.2]).T), 0.08)
    np.testing.assert_allclose(ring.points_xy_m[0], ring.points_xy_m[-1])  # closed


def view(track_ids: list[int], n_candidates: int, n_gaps: int) -> list[markers.MarkerSpec]:
    tracks = tracks_with(track_ids)
    line = np.column_stack([np.linspace(0, 0.1, 31), np.zeros(31)])
    gaps = [(np.array([0.1, 0.1 * i]), np.array([0.1, 0.1 * i + 0.05])) for i in range(n_gaps)]
    safe = SafeDistances(0.0, 0.1, tracks["id"].copy(), np.full((len(track_ids), 31), 0.07), 30)
    return markers.robot_view(
        line[0], gaps, [line] * n_candidates, line, tracks, safe, (0.35, 0.95), 3.0
    )


def test_board_keeps_ids_and_deletes_what_vanished() -> None:
    board = markers.MarkerBoard()
    first, gone = board.update(view([1, 2, 3], n_candidates=3, n_gaps=2))
    assert gone == []
    assert {m.key for m in first} >= {("goal", 0), ("plan", 0), ("candidates", 2), ("gaps", 1)}
    second, gone = board.update(view([2, 3, 4], n_candidates=1, n_gaps=2))
    assert gone == sorted(
        [(ns, 1) for ns in ("tracks", "track_covariance", "track_velocity", "safe_distance")]
        + [("candidates", 1), ("candidates", 2)]
    )
    # Track 2 keeps the same marker ids: its markers are replaced, not re-created.
    assert {k for k in (m.key for m in second) if k[1] == 2 and k[0].startswith("track")} == {
        ("tracks", 2),
        ("track_covariance", 2),
        ("track_velocity", 2),
    }
    _, gone = board.update(view([2, 3, 4], n_candidates=1, n_gaps=2))
    assert gone == []


def test_board_refuses_duplicate_keys() -> None:
    spec = markers.goal_marker((0.0, 0.0))
    with pytest.raises(ValueError, match="duplicate"):
        markers.MarkerBoard().update([spec, spec])


def test_marker_array_encodes_deletes_then_markers() -> None:
    tracks = tracks_with([5])
    tracks["cov"][0][:2, :2] = rotated(0.7, (9e-4, 1e-4))
    board = markers.MarkerBoard()
    board.update(view([5, 6], n_candidates=2, n_gaps=1))
    msg = cdr_round_trip(
        codecs.encode_markers(*board.update(markers.track_markers(tracks, 3.0)), 1_500_000_000)
    )
    assert isinstance(msg, MarkerArray)
    deletes = [m for m in msg.markers if m.action == Marker.DELETE]
    adds = [m for m in msg.markers if m.action == Marker.ADD]
    assert msg.markers[: len(deletes)] == deletes and len(adds) == 3
    assert ("track_velocity", 6) in {(m.ns, m.id) for m in deletes}
    assert ("goal", 0) in {(m.ns, m.id) for m in deletes}
    assert all(m.header.frame_id == "odom" and m.header.stamp.sec == 1 for m in msg.markers)
    ellipse = next(m for m in adds if m.ns == "track_covariance")
    k = math.sqrt(-2.0 * math.log(0.05))
    assert ellipse.type == Marker.CYLINDER and ellipse.id == 5
    assert math.isclose(ellipse.scale.x, 0.06 * k) and math.isclose(ellipse.scale.y, 0.02 * k)
    yaw = 2 * math.atan2(ellipse.pose.orientation.z, ellipse.pose.orientation.w)
    assert math.isclose(math.remainder(yaw - 0.7, math.pi), 0.0, abs_tol=1e-9)
    arrow = next(m for m in adds if m.ns == "track_velocity")
    assert arrow.type == Marker.ARROW and len(arrow.points) == 2
    assert math.isclose(arrow.points[1].x, 0.03) and math.isclose(arrow.points[1].y, -0.26)
