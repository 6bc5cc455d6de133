"""Test helpers: ray-cast lidar scans of circular agents.

Independent of ``hdagap_sim`` on purpose, so that tracking is tested against its own model of
the sensor: a beam returns when it truly meets an agent within ``range_max_m``; the return gets
Gaussian noise, and a noisy value above ``range_max_m`` reads ``inf``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pytest

from hdagap_msgs_py.types import LaserScanData, RobotState


@dataclass(frozen=True)
class SimulatedLidar:
    """The paper's sensor: 360 beams over 360 degrees, 0.2 m range, noise sigma 0.01 m."""

    radius_m: float = 0.05
    range_max_m: float = 0.2
    sigma_m: float = 0.01
    n_beams: int = 360

    def scan(
        self,
        centres_m: npt.ArrayLike,
        *,
        pose: RobotState | None = None,
        rng: np.random.Generator | None = None,
        stamp_s: float = 0.0,
    ) -> LaserScanData:
        """A scan from ``pose`` (default: origin, heading +x) of agents at ``centres_m`` (odom).

        Without ``rng`` the ranges are exact.
        """
        pose = pose or RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
        increment = 2 * math.pi / self.n_beams
        angles = -math.pi + increment * np.arange(self.n_beams) + pose.yaw_rad
        beams = np.column_stack([np.cos(angles), np.sin(angles)])
        rel = np.asarray(centres_m, dtype=float).reshape(-1, 2) - pose.position
        along = beams @ rel.T
        disc = along**2 - (np.sum(rel**2, axis=1) - self.radius_m**2)
        hit = (disc >= 0) & (along > 0)
        t = np.where(hit, along - np.sqrt(np.where(hit, disc, 0.0)), np.inf)
        true = t.min(axis=1) if len(rel) else np.full(self.n_beams, np.inf)
        noisy = true + (rng.normal(0.0, self.sigma_m, self.n_beams) if rng is not None else 0.0)
        ranges = np.where((true <= self.range_max_m) & (noisy <= self.range_max_m), noisy, np.inf)
        return LaserScanData(stamp_s, -math.pi, increment, 0.0, self.range_max_m, ranges)


@pytest.fixture
def lidar() -> SimulatedLidar:
    """The paper's lidar, simulated."""
    return SimulatedLidar()
