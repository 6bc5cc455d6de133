"""Perception ablation for the in-process benchmark: tracks taken from the simulator's truth.

Evaluation only. ``bench --oracle-tracks MODE`` replaces what the tracking core hands the
planner and the SSA with ground truth, so that a report can say how much of what fails is
perception and how much is planning and control. The stack itself never sees ground truth: no
node, and no benchmark run without this flag, has any way to reach it.

Modes (:data:`ORACLE_TRACKS`):

``none``
    The stack as it is: detection and tracking from the scan.
``in_range``
    Every agent whose nearest point lies within the lidar's range (and, for a scan covering a
    sector, whose centre lies inside the sector), at its true position and velocity, with zero
    covariance. Occlusion, merged agents, confirmation delay and estimation error are all gone:
    what is left is what the planner and the SSA do with perfect knowledge of what the sensor
    could reach.
``state``
    The tracker's own tracks (which exist, their ids and covariances), each moved onto the true
    position and velocity of the agent nearest it when that agent's centre is within one agent
    radius; tracks farther from every agent are left as they are. The difference to ``none`` is
    the cost of estimation error; the difference to ``in_range`` that of missing tracks, ghosts,
    duplicates and the covariances together (``held`` separates the missing tracks). A track
    on the blob of two agents moves onto the nearer one and leaves the other uncovered.
``velocity``
    The same, with the true velocity only: the tracker's positions are kept.
``held``
    The agents the tracker holds: each agent with a track's centre within one agent radius of
    its own (the agent nearest that track), once however many tracks sit on it, at its true
    position and velocity with zero covariance, as ``in_range`` gives it; ghosts (tracks near
    no agent) and duplicates are gone. The difference to ``in_range`` is that of the agents the
    tracker has no track for (hidden, merged into a blob, not yet confirmed); the difference to
    ``state`` that of ghosts, duplicates and the tracks' covariances.
``visible``
    The agents this scan shows: each agent that at least one of its beams meets first within
    the range (noise-free ray casting from the scan's pose), exactly, as ``in_range`` gives it.
    The agents hidden behind others are gone. The difference to ``in_range`` is what occlusion
    costs; the difference to ``held`` that of the agents the scan shows but the tracker has no
    track for (dropped or merged by the detector, not yet confirmed).

The tracking core still runs on every scan in every mode, so its counters and compute times
stay comparable with a run without the flag.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from hdagap_bringup.stack import scan_sector
from hdagap_msgs_py.types import TRACK_DTYPE, FloatArray, LaserScanData, RobotState
from hdagap_sim.lidar import first_circle_hit

ORACLE_TRACKS = ("none", "in_range", "state", "velocity", "held", "visible")
"""Values of ``bench --oracle-tracks``."""


class TruthSource(Protocol):
    """What the oracle reads from the simulator at the scan's time."""

    agent_xy_m: FloatArray
    agent_vel_mps: FloatArray
    agent_ids: np.ndarray


class Tracking(Protocol):
    """The tracking core the oracle wraps (:class:`~hdagap_bringup.stack.TrackingCore`)."""

    def step(self, scan: LaserScanData, odom: RobotState) -> np.ndarray: ...


class HasTracking(Protocol):
    """A stack with a tracking core (:class:`~hdagap_bringup.stack.NavigationStack`, a peer's)."""

    tracking: Any


def install(stack: HasTracking, truth: TruthSource, mode: str, agent_radius_m: float) -> None:
    """Make ``stack`` use ground-truth tracks of ``mode`` (``"none"``: leave it as it is)."""
    if mode not in ORACLE_TRACKS:
        raise ValueError(f"oracle_tracks must be one of {ORACLE_TRACKS}, got {mode!r}")
    if mode != "none":
        stack.tracking = OracleTracking(stack.tracking, truth, mode, agent_radius_m)


class OracleTracking:
    """A tracking core whose output is replaced with ground truth (see the module notes).

    Every attribute other than :meth:`step` is the wrapped core's (its tracker, counters and
    timings), so a stack uses it as it uses the core.
    """

    def __init__(
        self, inner: Tracking, truth: TruthSource, mode: str, agent_radius_m: float
    ) -> None:
        if mode not in ORACLE_TRACKS[1:]:
            raise ValueError(f"oracle mode must be one of {ORACLE_TRACKS[1:]}, got {mode!r}")
        if agent_radius_m <= 0:
            raise ValueError(f"agent_radius_m must be > 0, got {agent_radius_m}")
        self.inner = inner
        self.truth = truth
        self.mode = mode
        self.agent_radius_m = agent_radius_m

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def step(self, scan: LaserScanData, odom: RobotState) -> np.ndarray:
        """Run the wrapped core on the scan, then return the mode's tracks."""
        tracks = self.inner.step(scan, odom)
        xy = np.asarray(self.truth.agent_xy_m, dtype=float).reshape(-1, 2)
        vel = np.asarray(self.truth.agent_vel_mps, dtype=float).reshape(-1, 2)
        if self.mode == "in_range":
            return self._in_range(scan, odom, xy, vel)
        if self.mode == "held":
            return self._exact(held_agents(tracks, xy, self.agent_radius_m), xy, vel)
        if self.mode == "visible":
            return self._exact(visible_agents(scan, odom, xy, self.agent_radius_m), xy, vel)
        return snap_to_truth(tracks, xy, vel, self.agent_radius_m, position=self.mode == "state")

    def _in_range(
        self, scan: LaserScanData, odom: RobotState, xy: FloatArray, vel: FloatArray
    ) -> np.ndarray:
        rel = xy - odom.position
        seen = np.hypot(rel[:, 0], rel[:, 1]) - self.agent_radius_m < scan.range_max_m
        sector = scan_sector(scan, odom.yaw_rad)
        if sector is not None:
            first, last = sector
            middle = 0.5 * (first + last)
            off = np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - middle)))
            seen &= np.abs(off) <= 0.5 * (last - first)
        return self._exact(seen, xy, vel)

    def _exact(self, agents: np.ndarray, xy: FloatArray, vel: FloatArray) -> np.ndarray:
        """Tracks of the selected agents (a mask or indices) at their true state, no
        covariance."""
        ids = np.asarray(self.truth.agent_ids)[agents]
        out = np.zeros(len(ids), dtype=TRACK_DTYPE)
        out["id"] = ids
        out["x"], out["y"] = xy[agents].T
        out["vx"], out["vy"] = vel[agents].T
        out["radius"] = self.agent_radius_m
        return out


def track_agents(
    tracks: np.ndarray, agents_xy_m: FloatArray, agent_radius_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, agents)``: the tracks whose centre lies within ``agent_radius_m`` of an agent's,
    and for each the index of the agent nearest it."""
    if len(tracks) == 0 or len(agents_xy_m) == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    txy = np.column_stack([tracks["x"], tracks["y"]])
    dist = np.linalg.norm(txy[:, None] - agents_xy_m[None], axis=2)
    nearest = np.argmin(dist, axis=1)
    near = dist[np.arange(len(tracks)), nearest] < agent_radius_m
    return np.flatnonzero(near), nearest[near]


def held_agents(tracks: np.ndarray, agents_xy_m: FloatArray, agent_radius_m: float) -> np.ndarray:
    """Indices (ascending) of the agents the tracker holds (:func:`track_agents`), each once."""
    return np.unique(track_agents(tracks, agents_xy_m, agent_radius_m)[1])


def visible_agents(
    scan: LaserScanData, pose: RobotState, agents_xy_m: FloatArray, agent_radius_m: float
) -> np.ndarray:
    """Indices (ascending) of the agents that at least one of the scan's beams, cast noise-free
    from ``pose``, meets first within the scan's range."""
    first = first_circle_hit(
        pose.position, scan.angles_rad + pose.yaw_rad, agents_xy_m, agent_radius_m, scan.range_max_m
    )
    return np.unique(first[first >= 0])


def snap_to_truth(
    tracks: np.ndarray,
    agents_xy_m: FloatArray,
    agents_vel_mps: FloatArray,
    agent_radius_m: float,
    *,
    position: bool,
) -> np.ndarray:
    """A copy of ``tracks`` with each track within ``agent_radius_m`` of an agent's centre given
    that nearest agent's true velocity (and, with ``position``, its true position).

    Ids, radii and covariances stay the tracker's; tracks farther from every agent are unchanged.
    """
    out = tracks.copy()
    rows, agents = track_agents(out, agents_xy_m, agent_radius_m)
    out["vx"][rows], out["vy"][rows] = agents_vel_mps[agents].T
    if position:
        out["x"][rows], out["y"][rows] = agents_xy_m[agents].T
    return out
