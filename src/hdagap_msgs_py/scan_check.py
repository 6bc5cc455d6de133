"""Validation of incoming laser scans: every defect gets a defined meaning, never an exception.

A ``sensor_msgs/LaserScan`` from a simulator, a driver or a bag may carry what the detector must
not take at face value. :class:`ScanSanitizer` maps each scan onto the meaning the contract gives
(:class:`~hdagap_msgs_py.types.LaserScanData`: a finite range is a return, ``inf`` no return,
NaN an invalid beam) and names what it changed, one *cause* per kind of defect; :data:`MEANING`
says what each cause is and the meaning the scan then gets. Two causes reject the scan
(:data:`REJECTING`); the others keep it, with the defective beams marked invalid (NaN: no
return and no evidence of free space) or as no return (``inf``).

A rejected scan is still a time step: the tracker coasts through it (it predicts, and counts
no miss). Pure: no rclpy; the tracking node warns about each cause at a limited rate
(:class:`CauseLimiter`) and counts every cause.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from hdagap_msgs_py.types import SCAN_FRAME, LaserScanData

MEANING: dict[str, str] = {
    "nan_range": "NaN beams: invalid, ignored",
    "negative_range": "ranges <= 0 or -inf (REP 117: too close to measure): invalid, ignored",
    "below_range_min": "finite ranges in (0, range_min): invalid, ignored",
    "beyond_range_max": "finite ranges above range_max: no return (inf)",
    "bad_geometry": (
        "non-finite angles or range limits, angle_increment 0, range_max <= range_min or "
        "range_min < 0: scan rejected, the tracks coast"
    ),
    "empty_scan": "no beams: scan rejected, the tracks coast",
    "geometry_changed": (
        "beam count or angle_increment differ from the previous scan: taken as they are "
        "(angles from this scan's angle_min + i * angle_increment)"
    ),
    "partial_coverage": (
        "the beams cover less than 360 degrees: a partial field of view, nothing chained "
        "across the uncovered sector"
    ),
    "overlapping_coverage": "the beams cover more than 360 degrees: beams past one turn dropped",
    "time_backwards": "stamp older than the previous scan's (bag loop?): the tracks are reset",
    "unexpected_frame": "frame_id is not base_scan: taken as base_scan (no tf)",
}
"""What each cause is, and the meaning the scan gets (one line each, for logs and docs)."""

CAUSES = tuple(MEANING)
"""Every cause :class:`ScanSanitizer` may report, in the order it reports them."""

REJECTING = frozenset({"bad_geometry", "empty_scan"})
"""Causes that leave no usable beam: the scan is rejected."""

FULL_CIRCLE_TOL = 0.5
"""Beams cover a full turn when ``n * |angle_increment|`` is ``2 pi`` to within half an
increment (the detector's test, :mod:`hdagap_tracking.detection`)."""


@dataclass(frozen=True)
class SanitizedScan:
    """The outcome of :meth:`ScanSanitizer.check`.

    Attributes:
        scan: the scan with its ranges mapped onto the contract's meanings, or ``None`` when it
            was rejected (see :data:`REJECTING`).
        causes: what was found, in the order of :data:`CAUSES` (empty for a clean scan).
        stamp_s: the scan's stamp (also for a rejected scan, which is still a time step).
    """

    scan: LaserScanData | None
    causes: tuple[str, ...]
    stamp_s: float

    @property
    def time_backwards(self) -> bool:
        return "time_backwards" in self.causes


def covers_full_circle(n_beams: int, angle_increment_rad: float) -> bool:
    """Whether ``n_beams`` beams at ``angle_increment_rad`` span one full turn."""
    increment = abs(angle_increment_rad)
    return abs(n_beams * increment - 2 * math.pi) < FULL_CIRCLE_TOL * increment


class ScanSanitizer:
    """Checks scans one after the other (it remembers the previous stamp and geometry).

    Args:
        expected_frame: the frame scans should come in.
    """

    def __init__(self, expected_frame: str = SCAN_FRAME) -> None:
        self.expected_frame = expected_frame
        self._last_stamp_s: float | None = None
        self._last_geometry: tuple[int, float] | None = None

    def check(self, scan: LaserScanData) -> SanitizedScan:
        """The scan as the detector may take it, and the causes of what was changed."""
        causes: set[str] = set()
        stamp_s = float(scan.stamp_s)
        if self._last_stamp_s is not None and stamp_s < self._last_stamp_s:
            causes.add("time_backwards")
        self._last_stamp_s = stamp_s
        if scan.frame_id != self.expected_frame:
            causes.add("unexpected_frame")

        ranges = np.asarray(scan.ranges_m, dtype=float).ravel()
        limits = (scan.angle_min_rad, scan.angle_increment_rad, scan.range_min_m, scan.range_max_m)
        if (
            not all(math.isfinite(v) for v in limits)
            or scan.angle_increment_rad == 0.0
            or scan.range_min_m < 0.0
            or scan.range_max_m <= scan.range_min_m
        ):
            causes.add("bad_geometry")
        elif len(ranges) == 0:
            causes.add("empty_scan")
        if causes & REJECTING:
            return SanitizedScan(None, _ordered(causes), stamp_s)

        geometry = (len(ranges), float(scan.angle_increment_rad))
        if self._last_geometry is not None and geometry != self._last_geometry:
            causes.add("geometry_changed")
        self._last_geometry = geometry

        increment = abs(scan.angle_increment_rad)
        one_turn = round(2 * math.pi / increment)
        if len(ranges) * increment > 2 * math.pi + FULL_CIRCLE_TOL * increment:
            causes.add("overlapping_coverage")
            ranges = ranges[:one_turn]
        elif not covers_full_circle(len(ranges), scan.angle_increment_rad):
            causes.add("partial_coverage")

        clean = ranges.copy()
        with np.errstate(invalid="ignore"):
            nan = np.isnan(ranges)
            nonpositive = ranges <= 0.0  # includes -inf
            below = (ranges > 0.0) & (ranges < scan.range_min_m)
            beyond = np.isfinite(ranges) & (ranges > scan.range_max_m)
        for cause, mask in (
            ("nan_range", nan),
            ("negative_range", nonpositive),
            ("below_range_min", below),
            ("beyond_range_max", beyond),
        ):
            if mask.any():
                causes.add(cause)
        clean[nonpositive | below] = np.nan
        clean[beyond] = np.inf
        frame = self.expected_frame
        return SanitizedScan(
            replace(scan, ranges_m=clean, frame_id=frame), _ordered(causes), stamp_s
        )


def _ordered(causes: set[str]) -> tuple[str, ...]:
    return tuple(c for c in CAUSES if c in causes)


class CauseLimiter:
    """At most one warning per cause per ``period_s`` (a stuck defect would flood the log).

    Args:
        period_s: shortest time between two warnings about the same cause.
    """

    def __init__(self, period_s: float = 10.0) -> None:
        if not period_s >= 0:
            raise ValueError(f"period_s must be >= 0, got {period_s}")
        self.period_s = period_s
        self._last_s: dict[str, float] = {}
        self.suppressed: dict[str, int] = {}

    def allow(self, cause: str, now_s: float) -> bool:
        """Whether to warn about ``cause`` now (and remember that it was)."""
        last = self._last_s.get(cause)
        if last is not None and now_s - last < self.period_s:
            self.suppressed[cause] = self.suppressed.get(cause, 0) + 1
            return False
        self._last_s[cause] = now_s
        return True
