"""Multi-target tracking of agents: global nearest-neighbour association of Kalman tracks.

Each scan's detections update a set of constant-velocity Kalman tracks
(:mod:`hdagap_tracking.kalman`):

1. **Predict** every track to the scan's stamp. A stamp earlier than the last one (a replayed
   or restarted clock) resets the tracker and is counted.
2. **Gate and assign.** Track ``t`` and detection ``d`` are compatible when the squared
   Mahalanobis distance of the innovation, ``y^T S^-1 y`` with ``S = P_pos + R``, is within the
   chi-square gate ``chi2.ppf(gate_probability, 2)``. Compatible pairs are assigned one-to-one
   (``scipy.optimize.linear_sum_assignment``) minimising the summed negative log-likelihood
   ``y^T S^-1 y + ln det S``: the ``ln det S`` term keeps a track that has coasted (large ``S``)
   from taking a detection that a well-known track explains.
3. **Update** assigned tracks; a tentative track is confirmed after ``confirm_hits`` hits. A
   detection that may be the merged blob of its track and a missed neighbour counts with a
   covariance widened by half their separation. With ``beam_update`` (and the scan's returns
   given), a confirmed track that explains at least ``beam_min`` returns is updated from those
   instead, whether or not a detection was assigned to it (:mod:`hdagap_tracking.beams`): where
   agents overlap, each track takes the part of the blob that is its own. An update that moves
   the track outside the same chi-square gate (the returns are not its agent alone) is
   discarded, and the track takes its detection, if any, as without the returns.
4. **Misses.** A missed tentative track is deleted. A missed confirmed track is *expected to be
   seen* when its predicted nearest point lies well inside the sensor range and no detection
   explains its absence: none is nearer along its bearing (occlusion), none is within two radii
   (agents pass through each other and the detector may see one blob), and, for a scan that
   covers only a sector, the whole agent lies inside that sector. After
   ``max_misses`` consecutive such misses the track is deleted. Otherwise it coasts: its
   covariance grows by the model, and it is deleted once it has coasted ``max_coast_s`` or its
   position standard deviation exceeds ``max_position_sigma_m``.
5. **Birth.** Each detection left unassigned starts a tentative track at rest with velocity
   standard deviation ``initial_velocity_sigma_mps`` (agents' components reach 0.02 m/s), unless
   it lies within one radius of a confirmed track that explains it: inside that track's gate,
   beside the detection the track was assigned (a fragment of its agent), or between it and
   another confirmed track (one blob of both). A detection that no track near it can explain is
   an agent walking out of a blob it formed with an untracked one: it gets a track at once, not
   only once it is a radius away. With ``reacquire_m`` set, a detection that would start a track
   within that distance of a confirmed track missed in this scan (one that coasted or sat on a
   blob and drifted out of its agent's gate) restarts that track instead, keeping its id. With
   ``confirm_isolated_m`` set, a track born farther than that from every track and from the
   other detections starting tracks is confirmed at once: an agent coming into view is born
   apart from the rest, a spurious split beside its agent's track. Ids are never reused.

Only ``(detections, stamp, sensor origin, range)`` go in: no ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from hdagap_msgs_py.types import TRACK_DTYPE, Counters, FloatArray
from hdagap_msgs_py.validation import NON_NEGATIVE, OPEN_UNIT_INTERVAL, POSITIVE, at_least, require
from hdagap_tracking import beams as beams_mod
from hdagap_tracking import kalman
from hdagap_tracking.beams import BeamScan

_UNASSIGNABLE = 1e9
"""Assignment cost of a pair outside the gate."""


@dataclass(frozen=True)
class TrackerParams:
    """Parameters of :class:`MultiTargetTracker`.

    Attributes:
        agent_radius_m: radius reported for every track, and the scale of the occlusion,
            merge and birth rules.
        process_noise_q_m2ps3: white-noise acceleration spectral density of the model (see
            :mod:`hdagap_tracking.kalman`).
        measurement_sigma_m: standard deviation of a detected centre per axis, used when
            :meth:`MultiTargetTracker.update` gets no detection covariances. 3 mm is the
            detector's typical error within range (1-3 mm) with some margin.
        initial_velocity_sigma_mps: velocity standard deviation per axis of a new track. The
            paper's velocity components are uniform in +-[0.005, 0.02] m/s (RMS 0.014 m/s);
            0.025 m/s puts the largest at 0.8 sigma.
        gate_probability: probability mass of the chi-square (2 dof) validation gate; 0.999
            gives a gate of 13.8. A beam update must move its track within the same gate.
        confirm_hits: updates after which a tentative track is confirmed (and reported). Three
            scans (0.2 s) suppress the rare spurious split of one agent into two.
        max_misses: consecutive misses, while expected to be seen, that delete a confirmed
            track.
        max_coast_s: longest time a confirmed track is kept without an update.
        max_position_sigma_m: a coasting track whose position standard deviation (largest
            axis) exceeds this is deleted: it no longer says where the agent is.
        visibility_margin_m: a track is expected to be seen only when its predicted nearest
            point is this much inside the sensor range. The detector drops caps whose nearest
            point is within ~2 noise deviations of the range limit, and prediction errors add a
            little.
        beam_update: update confirmed tracks from the scan's returns they explain instead of
            from detections (:mod:`hdagap_tracking.beams`), when the update gets the beams. On
            by default since it passed a rule written down first, on fresh seeds
            (docs/experiments.md): paper-100 success 80.7 -> 85.3 %, paper-50 and paper-20 not
            worse. The ``human`` profile turns it off.
        beam_min: returns a confirmed track needs for a beam update; with fewer it takes its
            detection as before.
        beam_gate_sigmas: a return belongs to the track it meets first within this many
            standard deviations of the predicted range.
        beam_grazing_fraction: and only when its beam passes within this fraction of a radius
            of the predicted centre.
        beam_censor_sigmas: and only when the predicted range is this many range-noise
            deviations inside the maximum range (the detector's ``censoring_band_sigmas``):
            nearer the limit the returns that survive censoring read short.
        beam_rim_m: a return goes to no track when its beam passes within this much outside
            the predicted rim of a nearer one (whose edge may be off by a few mm).
        beam_floor_m: standard deviation of a bias shared by one agent's returns (the
            detector's ``covariance_floor_m``).
        beam_iterations: linearisation points of the iterated update.
        reacquire_m: a detection that would start a track, within this distance of a confirmed
            track that got no update in the same scan, restarts that track instead (the module
            notes, step 5); 0 turns it off. Off by default: with 0.1 m (two radii) paper-100's
            fresh seeds 23-24 gained 14 episodes and lost 14, and with ``confirm_hits`` 2 too it
            failed two rules on fresh seeds 29-40 (docs/experiments.md).
        confirm_isolated_m: a track born from a detection farther than this from every track
            and from every other detection that starts a track in the same scan is confirmed at
            once (the module notes, step 5); 0 turns it off. The price: a lone spurious
            detection is reported until its misses delete it (step 4). Off by default: with
            0.1 m paper-100's seeds 25-28 gained 38 episodes and lost 52 (docs/experiments.md).
    """

    agent_radius_m: float = 0.05
    process_noise_q_m2ps3: float = kalman.DEFAULT_PROCESS_NOISE_M2PS3
    measurement_sigma_m: float = 0.003
    initial_velocity_sigma_mps: float = 0.025
    gate_probability: float = 0.999
    confirm_hits: int = 3
    max_misses: int = 3
    max_coast_s: float = 2.0
    max_position_sigma_m: float = 0.05
    visibility_margin_m: float = 0.025
    beam_update: bool = True
    beam_min: int = 3
    beam_gate_sigmas: float = 3.0
    beam_grazing_fraction: float = 0.95
    beam_censor_sigmas: float = 2.0
    beam_rim_m: float = 0.005
    beam_floor_m: float = 0.0015
    beam_iterations: int = 3
    reacquire_m: float = 0.0
    confirm_isolated_m: float = 0.0

    def __post_init__(self) -> None:
        require(
            self,
            "tracker",
            agent_radius_m=POSITIVE,
            process_noise_q_m2ps3=NON_NEGATIVE,
            measurement_sigma_m=POSITIVE,
            initial_velocity_sigma_mps=POSITIVE,
            gate_probability=OPEN_UNIT_INTERVAL,
            confirm_hits=at_least(1),
            max_misses=at_least(1),
            max_coast_s=NON_NEGATIVE,
            max_position_sigma_m=POSITIVE,
            visibility_margin_m=NON_NEGATIVE,
            beam_min=at_least(1),
            beam_gate_sigmas=POSITIVE,
            beam_grazing_fraction=OPEN_UNIT_INTERVAL,
            beam_censor_sigmas=NON_NEGATIVE,
            beam_rim_m=NON_NEGATIVE,
            beam_floor_m=NON_NEGATIVE,
            beam_iterations=at_least(1),
            reacquire_m=NON_NEGATIVE,
            confirm_isolated_m=NON_NEGATIVE,
        )


class MultiTargetTracker:
    """Tracks of agents from per-scan detections (see the module notes).

    Attributes:
        params: tracker parameters.
        counters: event counts: ``tracker.births``, ``tracker.confirmations``,
            ``tracker.deletions_missed``, ``tracker.deletions_coasted``,
            ``tracker.deletions_uncertain``, ``tracker.births_suppressed``,
            ``tracker.time_reset``, ``tracker.beam_updates`` (track updates from the scan's
            returns), ``tracker.beam_updates_rejected`` (updates outside the gate, discarded).
    """

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = params or TrackerParams()
        self.counters = Counters()
        self._gate = float(chi2.ppf(self.params.gate_probability, 2))
        self._next_id = 1
        self.reset()

    def reset(self) -> None:
        """Drop every track and forget the time. Ids keep increasing: none is ever reused."""
        self._stamp_s: float | None = None
        self._ids = np.zeros(0, dtype=np.uint32)
        self._x = np.zeros((0, 4))
        self._p = np.zeros((0, 4, 4))
        self._hits = np.zeros(0, dtype=int)
        self._misses = np.zeros(0, dtype=int)
        self._last_hit_s = np.zeros(0)

    def tracks(self) -> np.ndarray:
        """Confirmed tracks at the last stamp, as a :data:`TRACK_DTYPE` table."""
        keep = self._confirmed
        out = np.zeros(int(keep.sum()), dtype=TRACK_DTYPE)
        out["id"] = self._ids[keep]
        out["x"], out["y"], out["vx"], out["vy"] = self._x[keep].T
        out["radius"] = self.params.agent_radius_m
        out["cov"] = self._p[keep]
        return out

    def update(
        self,
        detections_m: FloatArray,
        stamp_s: float,
        sensor_origin_xy_m: npt.ArrayLike,
        sensor_range_m: float,
        detection_cov_m2: FloatArray | None = None,
        sensor_sector_rad: tuple[float, float] | None = None,
        beams: BeamScan | None = None,
    ) -> None:
        """Advance to a scan and take in its detections.

        Args:
            detections_m: (k, 2) detected agent centres in ``odom``.
            stamp_s: the scan's time.
            sensor_origin_xy_m: where the scan was taken from, in ``odom``.
            sensor_range_m: the scan's maximum range.
            detection_cov_m2: (k, 2, 2) covariances of the detections; by default
                ``measurement_sigma_m^2 I``.
            sensor_sector_rad: for a scan that covers only a sector, its first and last beam
                bearing in ``odom`` (counter-clockwise); ``None`` for a full circle. Tracks not
                wholly inside it are not expected to be seen: they coast.
            beams: the scan's returns, for :attr:`TrackerParams.beam_update`.
        """
        prm = self.params
        z = np.asarray(detections_m, dtype=float).reshape(-1, 2)
        r = (
            np.broadcast_to(prm.measurement_sigma_m**2 * np.eye(2), (len(z), 2, 2))
            if detection_cov_m2 is None
            else np.asarray(detection_cov_m2, dtype=float).reshape(-1, 2, 2)
        )
        if self._stamp_s is not None and stamp_s < self._stamp_s:
            self.counters.incr("tracker.time_reset")
            self.reset()
        if self._stamp_s is not None and len(self._ids) > 0:
            self._x, self._p = kalman.predict(
                self._x, self._p, stamp_s - self._stamp_s, prm.process_noise_q_m2ps3
            )
        self._stamp_s = stamp_s

        track_rows, det_rows, gated = self._associate(z, r)
        beam_rows, owner = self._attribute_beams(beams)
        beam_rows, beam_x, beam_p = self._beam_posterior(beam_rows, beams, owner)
        seen = np.union1d(track_rows, beam_rows)
        fragments = self._fragments(z, gated, seen)
        missed = _complement(seen, len(self._ids))
        # Tracks updated from their returns take no detection.
        by_detection = ~np.isin(track_rows, beam_rows)
        det_tracks, det_used = track_rows[by_detection], det_rows[by_detection]
        r_used = self._merge_inflated(det_tracks, z[det_used], r[det_used], missed)
        self._update_assigned(det_tracks, z[det_used], r_used, stamp_s)
        self._commit_beams(beam_rows, beam_x, beam_p, stamp_s)
        origin = np.asarray(sensor_origin_xy_m, dtype=float)
        missed_ids = self._ids[missed]
        self._count_misses(missed, z, origin, sensor_range_m, sensor_sector_rad)
        self._delete_stale(stamp_s)
        unassigned = _complement(det_rows, len(z))
        suppressed = fragments[unassigned]
        self.counters.incr("tracker.births_suppressed", int(np.count_nonzero(suppressed)))
        newborn = unassigned[~suppressed]
        if prm.reacquire_m > 0.0:
            # Rows move as tracks are deleted: the missed tracks left, by id.
            missed = np.flatnonzero(np.isin(self._ids, missed_ids))
            newborn = self._reacquire(newborn, z, r, missed, stamp_s)
        self._birth(newborn, z, r, stamp_s)

    @property
    def _confirmed(self) -> npt.NDArray[np.bool_]:
        return self._hits >= self.params.confirm_hits

    def _associate(
        self, z: FloatArray, r: FloatArray
    ) -> tuple[np.ndarray, np.ndarray, npt.NDArray[np.bool_]]:
        """Gated one-to-one assignment: (track rows, detection rows) of the assigned pairs, and
        the (tracks, detections) gate matrix."""
        if len(self._ids) == 0 or len(z) == 0:
            return (
                np.zeros(0, dtype=int),
                np.zeros(0, dtype=int),
                np.zeros((len(self._ids), len(z)), dtype=bool),
            )
        y = z[None, :, :] - self._x[:, None, :2]
        s = self._p[:, None, :2, :2] + r[None, :, :, :]
        det = s[..., 0, 0] * s[..., 1, 1] - s[..., 0, 1] * s[..., 1, 0]
        # y^T S^-1 y with the closed-form inverse of a 2x2 matrix.
        d2 = (
            s[..., 1, 1] * y[..., 0] ** 2
            - (s[..., 0, 1] + s[..., 1, 0]) * y[..., 0] * y[..., 1]
            + s[..., 0, 0] * y[..., 1] ** 2
        ) / det
        gated = d2 <= self._gate
        cost = np.where(gated, d2 + np.log(det), _UNASSIGNABLE)
        rows, cols = linear_sum_assignment(cost)
        ok = gated[rows, cols]
        return rows[ok], cols[ok], gated

    def _fragments(
        self, z: FloatArray, gated: npt.NDArray[np.bool_], assigned: np.ndarray
    ) -> npt.NDArray[np.bool_]:
        """Detections that may be a fragment of a confirmed track, or the blob of several.

        A detection is one when it lies within one radius of a confirmed track's predicted
        centre and that track explains it: it is inside the track's gate, or the track was
        assigned another detection (the rest of its agent), or a second confirmed track lies
        within two radii of it too (one blob of both agents). Left over by the assignment, such
        a detection starts no track. Next to a single confirmed track that got no detection and
        cannot explain it, a detection does: the track has lost what it saw (an agent walking
        out of the blob it formed with an untracked one, which the track stays with).
        """
        confirmed = self._confirmed
        if len(z) == 0 or not confirmed.any():
            return np.zeros(len(z), dtype=bool)
        radius = self.params.agent_radius_m
        dist = _distances(self._x[confirmed, :2], z)
        seen = np.zeros(len(self._ids), dtype=bool)
        seen[assigned] = True
        blob_of_several = np.count_nonzero(dist < 2 * radius, axis=0) >= 2
        explains = gated[confirmed] | seen[confirmed, None] | blob_of_several[None, :]
        return np.any((dist < radius) & explains, axis=0)

    def _merge_inflated(
        self, rows: np.ndarray, z: FloatArray, r: FloatArray, missed: np.ndarray
    ) -> FloatArray:
        """Measurement covariances of assigned detections, widened where agents may merge.

        A detection within two radii of a missed confirmed track may be one blob of both
        agents, its centre anywhere between them. Its covariance gains ``g g^T`` for each such
        track, ``g`` half the predicted separation of the two tracks, so that the blob moves the
        track it updates by about as much as it deserves.
        """
        others = missed[self._confirmed[missed]]
        if len(rows) == 0 or len(others) == 0:
            return r
        half_gap = 0.5 * (self._x[None, others, :2] - self._x[rows, None, :2])
        near = _distances(z, self._x[others, :2]) < 2 * self.params.agent_radius_m
        half_gap *= near[..., None]
        return r + np.einsum("ami,amj->aij", half_gap, half_gap)

    def _attribute_beams(self, beams: BeamScan | None) -> tuple[np.ndarray, np.ndarray]:
        """The confirmed tracks with at least ``beam_min`` of the scan's returns, and the track
        row of each return (``-1``: none of those)."""
        prm = self.params
        none = np.zeros(0, dtype=int)
        if beams is None or not prm.beam_update or not self._confirmed.any():
            return none, np.full(0 if beams is None else len(beams.ranges_m), -1)
        confirmed = np.flatnonzero(self._confirmed)
        owner = beams_mod.attribute_beams(
            beams,
            self._x[confirmed, :2],
            self._p[confirmed, :2, :2],
            prm.agent_radius_m,
            prm.beam_gate_sigmas,
            prm.beam_grazing_fraction,
            prm.beam_censor_sigmas,
            prm.beam_rim_m,
        )
        owned = owner >= 0
        enough = np.bincount(owner[owned], minlength=len(confirmed)) >= prm.beam_min
        rows = np.full(len(owner), -1)
        keep = owned & enough[np.where(owned, owner, 0)]
        rows[keep] = confirmed[owner[keep]]
        return confirmed[enough], rows

    def _beam_posterior(
        self, rows: np.ndarray, beams: BeamScan | None, owner: np.ndarray
    ) -> tuple[np.ndarray, FloatArray, FloatArray]:
        """The rows whose beam update passes the gate, and the updated states and covariances
        (of every row; only those rows are to be taken)."""
        if len(rows) == 0 or beams is None:
            return rows, self._x, self._p
        prm = self.params
        x, p = beams_mod.update_from_beams(
            self._x,
            self._p,
            beams,
            owner,
            prm.agent_radius_m,
            prm.beam_floor_m,
            prm.beam_iterations,
        )
        d2 = beams_mod.shift_mahalanobis2(self._x[rows], self._p[rows], x[rows], p[rows])
        valid = d2 <= self._gate
        self.counters.incr("tracker.beam_updates_rejected", int(np.count_nonzero(~valid)))
        return rows[valid], x, p

    def _commit_beams(self, rows: np.ndarray, x: FloatArray, p: FloatArray, stamp_s: float) -> None:
        if len(rows) == 0:
            return
        self._x[rows], self._p[rows] = x[rows], p[rows]
        self.counters.incr("tracker.beam_updates", len(rows))
        self._mark_hit(rows, stamp_s)

    def _update_assigned(
        self, rows: np.ndarray, z: FloatArray, r: FloatArray, stamp_s: float
    ) -> None:
        if len(rows) == 0:
            return
        self._x[rows], self._p[rows] = kalman.update(self._x[rows], self._p[rows], z, r)
        self._mark_hit(rows, stamp_s)

    def _mark_hit(self, rows: np.ndarray, stamp_s: float) -> None:
        was_confirmed = self._confirmed[rows]
        self._hits[rows] += 1
        self._misses[rows] = 0
        self._last_hit_s[rows] = stamp_s
        self.counters.incr(
            "tracker.confirmations", int(np.count_nonzero(self._confirmed[rows] & ~was_confirmed))
        )

    def _count_misses(
        self,
        rows: np.ndarray,
        z: FloatArray,
        origin: FloatArray,
        sensor_range_m: float,
        sector_rad: tuple[float, float] | None,
    ) -> None:
        """Count misses of tracks expected to be seen; delete missed tentative tracks."""
        if len(rows) == 0:
            return
        prm = self.params
        # Positions relative to the sensor as complex numbers: bearings compare by products.
        rel = self._x[rows, 0] + 1j * self._x[rows, 1] - complex(origin[0], origin[1])
        dist = np.abs(rel)
        in_range = dist - prm.agent_radius_m < sensor_range_m - prm.visibility_margin_m
        if sector_rad is not None:
            # Bearing from the sector's middle, and the half-angle the agent subtends (all of it
            # within reach when the sensor is inside it).
            first, last = sector_rad
            middle = complex(np.cos(0.5 * (first + last)), np.sin(0.5 * (first + last)))
            off_middle = np.abs(np.angle(rel * middle.conjugate()))
            half_width = np.arcsin(np.minimum(prm.agent_radius_m / np.maximum(dist, 1e-12), 1.0))
            in_range &= off_middle + half_width <= 0.5 * (last - first)
        explained = np.zeros(len(rows), dtype=bool)
        if len(z) > 0:
            det_rel = z[:, 0] + 1j * z[:, 1] - complex(origin[0], origin[1])
            det_dist = np.abs(det_rel)
            merged = np.abs(rel[:, None] - det_rel[None, :]) < 2 * prm.agent_radius_m
            bearing_gap = np.abs(np.angle(rel[:, None] * det_rel.conjugate()[None, :]))
            shadow = np.arcsin(np.minimum(prm.agent_radius_m / det_dist, 1.0))
            occluded = (det_dist[None, :] < dist[:, None]) & (bearing_gap < shadow[None, :])
            explained = np.any(merged | occluded, axis=1)
        expected = in_range & ~explained
        self._misses[rows[expected]] += 1
        tentative = rows[~self._confirmed[rows]]
        self._remove(tentative)

    def _delete_stale(self, stamp_s: float) -> None:
        prm = self.params
        confirmed = self._confirmed
        missed = confirmed & (self._misses >= prm.max_misses)
        coasted = confirmed & ~missed & (stamp_s - self._last_hit_s > prm.max_coast_s)
        sigma2 = kalman.eigenvalues_2x2(self._p[:, :2, :2])[:, 0]
        uncertain = confirmed & ~missed & ~coasted & (sigma2 > prm.max_position_sigma_m**2)
        self.counters.incr("tracker.deletions_missed", int(np.count_nonzero(missed)))
        self.counters.incr("tracker.deletions_coasted", int(np.count_nonzero(coasted)))
        self.counters.incr("tracker.deletions_uncertain", int(np.count_nonzero(uncertain)))
        self._remove(np.flatnonzero(missed | coasted | uncertain))

    def _reacquire(
        self, cols: np.ndarray, z: FloatArray, r: FloatArray, missed: np.ndarray, stamp_s: float
    ) -> np.ndarray:
        """Restart missed confirmed tracks at new detections near them; returns the detections
        left to start tracks.

        A track that coasted behind another agent, or sat on the blob of two, may have learned a
        wrong velocity and drifted out of its agent's gate: when the agent shows again, its
        detection is too far to be assigned, and the track would linger as a ghost beside a new
        one. Within ``reacquire_m`` of such a track (confirmed, missed in this scan) the
        detection takes the track over, one to one by distance: the track keeps its id and
        restarts at the detection with a new track's covariance and velocity.
        """
        others = missed[self._confirmed[missed]]
        if len(cols) == 0 or len(others) == 0:
            return cols
        dist = _distances(self._x[others, :2], z[cols])
        near = dist <= self.params.reacquire_m
        rows, picks = linear_sum_assignment(np.where(near, dist, _UNASSIGNABLE))
        ok = near[rows, picks]
        rows, picks = others[rows[ok]], cols[picks[ok]]
        if len(rows) == 0:
            return cols
        self._x[rows], self._p[rows] = self._new_states(z[picks], r[picks])
        self._mark_hit(rows, stamp_s)
        self.counters.incr("tracker.reacquisitions", len(rows))
        return np.setdiff1d(cols, picks)

    def _new_states(self, z: FloatArray, r: FloatArray) -> tuple[FloatArray, FloatArray]:
        """A new track's state and covariance at each detection: at rest, the detection's
        covariance, velocity standard deviation ``initial_velocity_sigma_mps`` per axis."""
        x = np.zeros((len(z), 4))
        x[:, :2] = z
        p = np.zeros((len(z), 4, 4))
        p[:, :2, :2] = r
        p[:, 2, 2] = p[:, 3, 3] = self.params.initial_velocity_sigma_mps**2
        return x, p

    def _birth(self, cols: np.ndarray, z: FloatArray, r: FloatArray, stamp_s: float) -> None:
        prm = self.params
        n = len(cols)
        if n == 0:
            return
        x, p = self._new_states(z[cols], r[cols])
        hits = np.where(self._isolated(z[cols]), prm.confirm_hits, 1)
        ids = np.arange(self._next_id, self._next_id + n, dtype=np.uint32)
        self._next_id += n
        self._ids = np.concatenate([self._ids, ids])
        self._x = np.concatenate([self._x, x])
        self._p = np.concatenate([self._p, p])
        self._hits = np.concatenate([self._hits, hits])
        self._misses = np.concatenate([self._misses, np.zeros(n, dtype=int)])
        self._last_hit_s = np.concatenate([self._last_hit_s, np.full(n, stamp_s)])
        self.counters.incr("tracker.births", n)
        # A track born confirmed (confirm_hits = 1, or isolated) counts as confirmed at once.
        self.counters.incr("tracker.confirmations", int(np.count_nonzero(hits >= prm.confirm_hits)))

    def _isolated(self, z: FloatArray) -> npt.NDArray[np.bool_]:
        """Which of the detections starting tracks lie farther than ``confirm_isolated_m`` from
        every track and from each other: an agent coming into view, not a piece of one."""
        reach = self.params.confirm_isolated_m
        if reach <= 0.0:
            return np.zeros(len(z), dtype=bool)
        dist = _distances(z, np.concatenate([self._x[:, :2], z]))
        # A detection is no neighbour of itself.
        dist[np.arange(len(z)), len(self._x) + np.arange(len(z))] = np.inf
        return np.all(dist > reach, axis=1)

    def _remove(self, rows: np.ndarray) -> None:
        if len(rows) == 0:
            return
        keep = np.ones(len(self._ids), dtype=bool)
        keep[rows] = False
        self._ids = self._ids[keep]
        self._x = self._x[keep]
        self._p = self._p[keep]
        self._hits = self._hits[keep]
        self._misses = self._misses[keep]
        self._last_hit_s = self._last_hit_s[keep]


def _distances(a: FloatArray, b: FloatArray) -> FloatArray:
    """(len(a), len(b)) Euclidean distances between the rows of two (k, 2) point arrays."""
    return np.hypot(*(a[:, None] - b[None, :]).transpose(2, 0, 1))


def _complement(rows: np.ndarray, n: int) -> np.ndarray:
    """Indices in ``range(n)`` not in ``rows``."""
    mask = np.ones(n, dtype=bool)
    mask[rows] = False
    return np.flatnonzero(mask)
