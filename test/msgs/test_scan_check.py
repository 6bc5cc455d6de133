"""Scan validation: each defect gets its defined meaning and is named once."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hdagap_msgs_py.scan_check import CAUSES, CauseLimiter, ScanSanitizer, covers_full_circle
from hdagap_msgs_py.types import LaserScanData


def _scan(ranges: list[float] | np.ndarray, **changes: object) -> LaserScanData:
    n = len(ranges)
    base = LaserScanData(
        stamp_s=1.0,
        angle_min_rad=-math.pi,
        angle_increment_rad=2 * math.pi / n if n else 0.1,
        range_min_m=0.01,
        range_max_m=0.2,
        ranges_m=np.asarray(ranges, dtype=float),
    )
    return replace(base, **changes)  # type: ignore[arg-type]


def test_clean_scan_passes_unchanged() -> None:
    ranges = np.full(360, np.inf)
    ranges[10:20] = 0.1
    out = ScanSanitizer().check(_scan(ranges))
    assert out.causes == ()
    assert out.scan is not None
    np.testing.assert_array_equal(out.scan.ranges_m, ranges)


def test_each_bad_range_gets_its_meaning() -> None:
    ranges = np.full(8, 0.1)
    ranges[0] = np.nan
    ranges[1] = -0.05
    ranges[2] = -np.inf
    ranges[3] = 0.0
    ranges[4] = 0.005  # below range_min
    ranges[5] = 0.5  # beyond range_max
    ranges[6] = np.inf  # no return: the contract's own value, not a defect
    out = ScanSanitizer().check(_scan(ranges))
    assert out.causes == ("nan_range", "negative_range", "below_range_min", "beyond_range_max")
    assert out.scan is not None
    clean = out.scan.ranges_m
    assert np.isnan(clean[:5]).all()
    assert clean[5] == np.inf and clean[6] == np.inf
    assert clean[7] == 0.1


@pytest.mark.parametrize(
    ("changes", "cause"),
    [
        ({"angle_increment_rad": 0.0}, "bad_geometry"),
        ({"angle_increment_rad": math.nan}, "bad_geometry"),
        ({"angle_min_rad": math.inf}, "bad_geometry"),
        ({"range_max_m": math.nan}, "bad_geometry"),
        ({"range_max_m": 0.005}, "bad_geometry"),
        ({"range_min_m": -1.0}, "bad_geometry"),
        ({"ranges_m": np.zeros(0)}, "empty_scan"),
    ],
)
def test_unusable_scans_are_rejected(changes: dict[str, object], cause: str) -> None:
    out = ScanSanitizer().check(_scan(np.full(36, 0.1), **changes))
    assert out.scan is None
    assert cause in out.causes
    assert out.stamp_s == 1.0


def test_partial_and_overlapping_coverage() -> None:
    half = _scan(np.full(180, np.inf), angle_increment_rad=math.radians(1.0))
    assert ScanSanitizer().check(half).causes == ("partial_coverage",)
    over = _scan(np.arange(1, 371, dtype=float), angle_increment_rad=math.radians(1.0))
    out = ScanSanitizer().check(over)
    assert out.causes == ("beyond_range_max", "overlapping_coverage")
    assert out.scan is not None and len(out.scan.ranges_m) == 360
    # A partial field of view with its beams on both end angles (fov / (n - 1)) that happens
    # to close the circle is a full scan.
    assert covers_full_circle(360, math.radians(359.0) / 359)
    assert not covers_full_circle(360, math.radians(270.0) / 359)


def test_geometry_change_time_backwards_and_frame_are_named() -> None:
    sanitizer = ScanSanitizer()
    assert sanitizer.check(_scan(np.full(360, np.inf), stamp_s=5.0)).causes == ()
    changed = sanitizer.check(_scan(np.full(720, np.inf), stamp_s=5.1))
    assert changed.causes == ("geometry_changed",)
    assert sanitizer.check(_scan(np.full(720, np.inf), stamp_s=5.2)).causes == ()
    back = sanitizer.check(_scan(np.full(720, np.inf), stamp_s=0.1))
    assert back.causes == ("time_backwards",) and back.time_backwards
    framed = sanitizer.check(_scan(np.full(720, np.inf), stamp_s=0.2, frame_id="laser"))
    assert framed.causes == ("unexpected_frame",)
    assert framed.scan is not None and framed.scan.frame_id == "base_scan"


def test_causes_are_listed_in_check_order() -> None:
    ranges = np.array([np.nan, 0.5, -1.0] + [0.1] * 5)
    out = ScanSanitizer().check(_scan(ranges, frame_id="odom"))
    assert list(out.causes) == sorted(out.causes, key=CAUSES.index)


def test_cause_limiter_limits_each_cause_on_its_own() -> None:
    limiter = CauseLimiter(period_s=10.0)
    assert limiter.allow("nan_range", 0.0)
    assert not limiter.allow("nan_range", 5.0)
    assert limiter.allow("empty_scan", 5.0)
    assert limiter.allow("nan_range", 10.0)
    assert limiter.suppressed == {"nan_range": 1}
    with pytest.raises(ValueError, match="period_s"):
        CauseLimiter(-1.0)
