"""Inflated egocircle: how inflated agent circles look from the robot point (paper section 2).

Each agent ``j`` at ``o_j`` is inflated to radius ``r_j`` (its robust safe distance), which turns
the robot into a point. Seen from the origin ``p``, the inflated circle covers the bearings
``[beta_j - alpha_j, beta_j + alpha_j]`` with ``beta_j = atan2(o_j - p)`` and
``alpha_j = asin(r_j / rho_j)``, ``rho_j = |o_j - p|``. The two tangent points lie at distance
``sqrt(rho_j^2 - r_j^2)`` along the bearings ``beta_j -+ alpha_j`` (right, then left, going
counter-clockwise). An origin inside an inflated circle sees it cover a half-plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdagap_msgs_py.types import FloatArray


@dataclass(frozen=True)
class InflatedEgocircle:
    """Polar view of inflated circles from one origin; arrays share a leading shape ``(..., m)``."""

    bearing_rad: FloatArray
    half_width_rad: FloatArray
    tangent_range_m: FloatArray

    @property
    def right_rad(self) -> FloatArray:
        """Clockwise edge (right tangent bearing) of each circle."""
        return self.bearing_rad - self.half_width_rad

    @property
    def left_rad(self) -> FloatArray:
        """Counter-clockwise edge (left tangent bearing) of each circle."""
        return self.bearing_rad + self.half_width_rad

    def __getitem__(self, index: int) -> InflatedEgocircle:
        """The circles at one leading index, e.g. one step of a horizon computed at once."""
        return InflatedEgocircle(
            self.bearing_rad[index], self.half_width_rad[index], self.tangent_range_m[index]
        )

    def joined(self, other: InflatedEgocircle) -> InflatedEgocircle:
        """Both views' circles along the last axis, this one's first (same origin)."""
        return InflatedEgocircle(
            np.concatenate([self.bearing_rad, other.bearing_rad], axis=-1),
            np.concatenate([self.half_width_rad, other.half_width_rad], axis=-1),
            np.concatenate([self.tangent_range_m, other.tangent_range_m], axis=-1),
        )


def inflated_egocircle(
    origin_xy_m: FloatArray, centers_xy_m: FloatArray, radii_m: FloatArray | float
) -> InflatedEgocircle:
    """Compute bearings, angular half widths and tangent lengths (vectorised over ``(..., m)``)."""
    rel = np.asarray(centers_xy_m, dtype=float) - np.asarray(origin_xy_m, dtype=float)
    rho = np.hypot(rel[..., 0], rel[..., 1])
    radii = np.broadcast_to(np.asarray(radii_m, dtype=float), rho.shape)
    inside = rho <= radii
    ratio = np.where(inside, 1.0, radii / np.maximum(rho, 1e-12))
    return InflatedEgocircle(
        bearing_rad=np.arctan2(rel[..., 1], rel[..., 0]),
        half_width_rad=np.arcsin(np.clip(ratio, 0.0, 1.0)),
        tangent_range_m=np.sqrt(np.maximum(rho**2 - radii**2, 0.0)),
    )


def tangent_points(
    origin_xy_m: FloatArray, ego: InflatedEgocircle
) -> tuple[FloatArray, FloatArray]:
    """Right and left tangent points ``(..., m, 2)`` in the origin's frame of reference (world)."""
    origin = np.asarray(origin_xy_m, dtype=float)
    rng = ego.tangent_range_m[..., None]
    right = origin + rng * np.stack([np.cos(ego.right_rad), np.sin(ego.right_rad)], axis=-1)
    left = origin + rng * np.stack([np.cos(ego.left_rad), np.sin(ego.left_rad)], axis=-1)
    return right, left
