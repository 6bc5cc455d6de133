"""Property-based round trips of every typed table and scan/plan codec, through CDR.

Any values a structured array can hold (NaN and infinities included, any bit pattern) must come
back bit for bit; the scan and the plan must come back as :mod:`hdagap_msgs_py.wire` models
their trip.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from rclpy.serialization import deserialize_message, serialize_message

from hdagap_msgs_py import codecs, wire
from hdagap_msgs_py.types import (
    GROUND_TRUTH_DTYPE,
    TRACK_DTYPE,
    LaserScanData,
    Plan,
    SafeDistances,
)

PROPERTY = settings(max_examples=60, deadline=None)
STAMP_NS = st.integers(0, (2**31 - 2) * 10**9)
"""builtin_interfaces/Time holds int32 seconds; a float64 of seconds rounds near the top."""


def cdr_round_trip(msg: Any) -> Any:
    return deserialize_message(serialize_message(msg), type(msg))


@PROPERTY
@given(tracks=hnp.arrays(TRACK_DTYPE, st.integers(0, 12)), stamp_ns=STAMP_NS)
def test_tracks_round_trip_any_values(tracks: np.ndarray, stamp_ns: int) -> None:
    msg = cdr_round_trip(codecs.encode_tracks(tracks, stamp_ns))
    decoded = codecs.decode_tracks(msg)
    assert decoded.dtype == TRACK_DTYPE
    assert decoded.tobytes() == tracks.tobytes()
    assert codecs.table_stamp_ns(msg) == stamp_ns


@PROPERTY
@given(agents=hnp.arrays(GROUND_TRUTH_DTYPE, st.integers(0, 12)), stamp_ns=STAMP_NS)
def test_ground_truth_round_trips_any_values(agents: np.ndarray, stamp_ns: int) -> None:
    msg = cdr_round_trip(codecs.encode_ground_truth(agents, stamp_ns))
    assert codecs.decode_ground_truth(msg).tobytes() == agents.tobytes()
    assert codecs.table_stamp_ns(msg) == stamp_ns


@st.composite
def safe_distances(draw: st.DrawFn) -> tuple[SafeDistances, int]:
    n_tracks = draw(st.integers(0, 8))
    horizon = draw(st.integers(0, 40))
    stamp_ns = draw(STAMP_NS)
    ids = draw(hnp.arrays(np.uint32, n_tracks, unique=True))
    d_safe = draw(hnp.arrays(np.float64, (n_tracks, horizon + 1)))
    replan = draw(st.integers(0, horizon)) if n_tracks else horizon
    safe = SafeDistances(wire.s_from_ns(stamp_ns), 0.1, ids, d_safe, replan)
    return safe, stamp_ns


@PROPERTY
@given(case=safe_distances())
def test_safe_distances_round_trip_any_values(case: tuple[SafeDistances, int]) -> None:
    safe, stamp_ns = case
    msg = cdr_round_trip(codecs.encode_safe_distances(safe, stamp_ns))
    decoded = codecs.decode_safe_distances(msg, dt_s=0.1)
    assert codecs.table_stamp_ns(msg) == stamp_ns
    assert decoded.stamp_s == safe.stamp_s and decoded.replan_step == safe.replan_step
    assert decoded.track_ids.tobytes() == safe.track_ids.tobytes()
    assert decoded.d_safe_m.shape == safe.d_safe_m.shape
    assert decoded.d_safe_m.tobytes() == safe.d_safe_m.tobytes()


@PROPERTY
@given(
    ranges=hnp.arrays(np.float64, st.integers(0, 720)),
    angle_min=st.floats(-4.0, 4.0),
    increment=st.floats(-0.1, 0.1),
    range_min=st.floats(0.0, 1.0),
    range_max=st.floats(0.0, 100.0),
    stamp_ns=STAMP_NS,
    frame=st.sampled_from(["base_scan", "laser", "odom"]),
)
def test_scan_round_trip_is_the_wire_model_for_any_ranges(
    ranges: np.ndarray,
    angle_min: float,
    increment: float,
    range_min: float,
    range_max: float,
    stamp_ns: int,
    frame: str,
) -> None:
    with np.errstate(over="ignore"):
        scan = LaserScanData(
            wire.s_from_ns(stamp_ns), angle_min, increment, range_min, range_max, ranges, frame
        )
        expected = wire.wire_scan(scan)  # ranges beyond float32 become inf
        decoded = codecs.decode_scan(cdr_round_trip(codecs.encode_scan(scan)))
    assert decoded.stamp_s == expected.stamp_s and decoded.frame_id == frame
    for name in ("angle_min_rad", "angle_increment_rad", "range_min_m", "range_max_m"):
        assert getattr(decoded, name) == getattr(expected, name)
    np.testing.assert_array_equal(decoded.ranges_m, expected.ranges_m)  # NaN and inf included


@PROPERTY
@given(
    positions=hnp.arrays(
        np.float64,
        st.tuples(st.integers(0, 40), st.just(2)),
        elements=st.floats(-1e6, 1e6, allow_nan=False),
    ),
    step=st.integers(0, 10**6),
)
def test_plan_round_trip_is_the_wire_model(positions: np.ndarray, step: int) -> None:
    plan = Plan(step * 0.1, 0.1, positions)
    decoded = codecs.decode_plan(cdr_round_trip(codecs.encode_plan(plan)), dt_s=0.1)
    expected = wire.wire_plan(plan)
    assert decoded.stamp_s == expected.stamp_s and decoded.dt_s == expected.dt_s
    np.testing.assert_array_equal(decoded.positions_m, expected.positions_m)
