#!/usr/bin/env python
"""How far off is a constant-velocity prediction of the recorded people (ETH / Hotel)?

    python scripts/prediction_error.py
    python scripts/prediction_error.py --horizons 0.5 1 2 3 --by-speed

Data only, no stack: every person of the packaged sequences (``hdagap_sim/data``), sampled every
``--dt`` seconds as the replay interpolates them (linearly between the 0.4 s rows), is predicted
``H`` seconds ahead at constant velocity from each sample, and the distance to where the person
really is then is the error. People with a gap in their rows are left out. Velocities:

* ``last step``: the true velocity over the last sample interval (what ``bench --oracle-tracks
  in_range`` hands the stack);
* ``mean W s``: the mean velocity over the last ``W`` seconds;
* ``Kalman q``: the tracker's constant-velocity filter (:mod:`hdagap_tracking.kalman`, process
  noise ``q``, measurement sigma ``--sigma``) on the positions with ``--noise`` metres of
  Gaussian noise per axis (seeded by ``--seed`` and the person, the same for every ``q``),
  predicting from its own position and velocity.

Prints one Markdown table per sequence: median / p90 error per estimator and horizon, with
``--by-speed`` the ``last step`` errors by the person's speed, and with ``--along-across`` the
same errors split into their part along the person's direction of motion (a change of pace)
and across it (a turn), for people walking at 0.5 m/s or faster. The README's "Real crowds: asking
more room of later passes" quotes the default run.

``--social-force A:B ...`` also predicts everyone present at once with a social-force model
(Helbing and Molnar 1995): each person relaxes (``--tau``) toward the velocity they have now
and is pushed from every other by ``A exp((r - d) / B)`` m/s^2, ``d`` the centre distance,
``r`` two radii (0.6 m), weighted by 0.35 for people behind them; velocities are the mean of the
last 0.4 s; ``A`` 0 is constant velocity on the same samples.
"""

from __future__ import annotations

import argparse
import itertools
from collections.abc import Iterator

import numpy as np

from hdagap_sim.recorded import ROW_PERIOD_S, SEQUENCES, load_recording, replay_grid
from hdagap_tracking import kalman

SPEED_BINS = (0.0, 0.5, 1.0, 1.5, 2.0, np.inf)


def tracks(name: str, dt_s: float, min_rows: int = 8) -> Iterator[np.ndarray]:
    """Each person's positions as the replay resamples them every ``dt_s``
    (:func:`~hdagap_sim.recorded.replay_grid`), people with fewer than ``min_rows`` rows or a
    gap between two rows left out."""
    rec = load_recording(name)
    ids, counts = np.unique(rec.ped_id, return_counts=True)
    same = np.diff(rec.ped_id) == 0  # rows are sorted by id, then time
    gapped = rec.ped_id[1:][same & (np.diff(rec.time_s) > ROW_PERIOD_S * 1.05)]
    keep = set(ids[counts >= min_rows].tolist()) - set(gapped.tolist())
    grid = replay_grid(name, dt_s)
    step = np.repeat(np.arange(grid.n_steps), np.diff(grid.offsets))
    order = np.lexsort((step, grid.ped_id))  # by person, then time
    ped, xy = grid.ped_id[order], grid.xy_m[order]
    for rows in np.split(np.arange(len(ped)), np.flatnonzero(np.diff(ped)) + 1):
        if int(ped[rows[0]]) in keep:
            yield xy[rows]


def kalman_states(z: np.ndarray, dt_s: float, q: float, sigma_m: float) -> np.ndarray:
    """(n, 4) filtered states of one person's measured positions ``z``, filtered as measurements
    of standard deviation ``sigma_m`` (the tracker's ``measurement_sigma_m``)."""
    x = np.array([[*z[0], 0.0, 0.0]])
    cov = np.diag([sigma_m**2, sigma_m**2, 1.0, 1.0])[None]
    r = np.eye(2)[None] * sigma_m**2
    out = np.zeros((len(z), 4))
    for k in range(len(z)):
        if k:
            x, cov = kalman.predict(x, cov, dt_s, q)
        x, cov = kalman.update(x, cov, z[k][None], r)
        out[k] = x[0]
    return out


def positions_by_step(name: str, dt_s: float) -> list[dict[int, np.ndarray]]:
    """Who is where at each grid step of the replay (:func:`~hdagap_sim.recorded.replay_grid`),
    as ``{person: position}`` per step."""
    grid = replay_grid(name, dt_s)
    return [
        dict(zip(grid.ped_id[a:b].tolist(), grid.xy_m[a:b], strict=True))
        for a, b in itertools.pairwise(grid.offsets)
    ]


def social_force_errors(
    at: list[dict[int, np.ndarray]],
    dt_s: float,
    horizons: list[float],
    strength: float,
    range_m: float,
    tau_s: float,
) -> dict[float, np.ndarray]:
    """Errors of predicting everyone present (``at``, :func:`positions_by_step`) at every fifth
    grid step ``h`` seconds ahead with a social-force model among the people (``strength`` 0:
    constant velocity), people present at both ends only."""
    w, steps = round(0.4 / dt_s), [round(h / dt_s) for h in horizons]
    errors: dict[float, list[np.ndarray]] = {h: [] for h in horizons}
    for k in range(w, len(at) - max(steps), 5):
        ids = [i for i in at[k] if i in at[k - w]]
        if not ids:
            continue
        q = np.array([at[k][i] for i in ids])
        v = (q - np.array([at[k - w][i] for i in ids])) / (w * dt_s)
        preferred, u = v.copy(), v.copy()
        predicted = {}
        for t in range(1, max(steps) + 1):
            d = q[:, None, :] - q[None, :, :]
            dist = np.hypot(d[..., 0], d[..., 1]) + np.eye(len(q)) * 1e9
            away = d / dist[..., None]
            heading = u / (np.hypot(*u.T)[:, None] + 1e-9)
            ahead = -(away * heading[:, None, :]).sum(-1)  # cos of the other's bearing
            weight = 0.35 + 0.65 * (1.0 + ahead) / 2.0
            push = strength * np.exp((0.6 - dist) / range_m) * weight
            u = u + dt_s * ((preferred - u) / tau_s + (push[..., None] * away).sum(1))
            q = q + dt_s * u
            predicted[t] = q.copy()
        for h_s, h in zip(horizons, steps, strict=True):
            there = [j for j, i in enumerate(ids) if i in at[k + h]]
            truth = np.array([at[k + h][ids[j]] for j in there]).reshape(-1, 2)
            errors[h_s].append(np.hypot(*(predicted[h][there] - truth).T))
    return {h: np.concatenate(e) for h, e in errors.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequences", nargs="+", default=list(SEQUENCES), choices=SEQUENCES)
    ap.add_argument("--horizons", nargs="+", type=float, default=[1.0, 2.0], help="seconds ahead")
    ap.add_argument("--dt", type=float, default=0.1, help="sample interval, s (the control step)")
    ap.add_argument("--windows", nargs="+", type=float, default=[0.4, 1.2], help="mean over, s")
    ap.add_argument("--q", nargs="+", type=float, default=[0.05], help="Kalman process noise")
    ap.add_argument("--noise", type=float, default=0.02, help="noise on the positions, m")
    ap.add_argument(
        "--sigma",
        type=float,
        default=0.03,
        help="the filter's measurement sigma, m (the human profile's)",
    )
    ap.add_argument("--warmup", type=float, default=2.0, help="samples skipped per person, s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--by-speed", action="store_true")
    ap.add_argument("--along-across", action="store_true")
    ap.add_argument(
        "--social-force",
        nargs="*",
        default=[],
        metavar="A:B",
        help="social-force strengths (m/s^2) and ranges (m) to compare with A 0",
    )
    ap.add_argument("--tau", type=float, default=0.5, help="social-force relaxation time, s")
    a = ap.parse_args()
    if a.warmup < max(a.windows):
        ap.error("--warmup must cover the longest of --windows")
    forces = [(0.0, 1.0)]
    for spec in a.social_force:
        try:
            strength, range_m = (float(x) for x in spec.split(":"))
        except ValueError:
            ap.error(f"--social-force takes A:B pairs of numbers, got {spec!r}")
        if strength < 0 or range_m <= 0:
            ap.error(f"--social-force {spec}: A must be >= 0 and B > 0")
        forces.append((strength, range_m))
    if a.tau <= 0:
        ap.error("--tau must be positive")
    warm = round(a.warmup / a.dt)
    for name in a.sequences:
        errors: dict[tuple[str, float], list[np.ndarray]] = {}
        speeds: dict[float, list[np.ndarray]] = {}
        # |error| along and across the direction of motion, per horizon: (n, 2) blocks.
        parts: dict[float, list[np.ndarray]] = {}
        for person, p in enumerate(tracks(name, a.dt)):
            # The same noise for every q: the filters are compared on the same measurements.
            rng = np.random.default_rng([a.seed, SEQUENCES.index(name), person])
            z = p + rng.normal(0.0, a.noise, p.shape)
            filtered = {q: kalman_states(z, a.dt, q, a.sigma) for q in a.q}
            for h_s in a.horizons:
                h = round(h_s / a.dt)
                k = np.arange(max(warm, 1), len(p) - h)
                if len(k) == 0:
                    continue
                future = p[k + h]
                last = (p[k] - p[k - 1]) / a.dt
                guesses = {"last step": (p[k], last)}
                for w_s in a.windows:
                    w = round(w_s / a.dt)
                    guesses[f"mean {w_s:g} s"] = (p[k], (p[k] - p[k - w]) / w_s)
                for q, s in filtered.items():
                    guesses[f"Kalman q {q:g}"] = (s[k, :2], s[k, 2:])
                for label, (pos, vel) in guesses.items():
                    err = np.hypot(*(pos + h_s * vel - future).T)
                    errors.setdefault((label, h_s), []).append(err)
                speed = np.hypot(*last.T)
                speeds.setdefault(h_s, []).append(speed)
                err_xy = p[k] + h_s * last - future
                with np.errstate(invalid="ignore", divide="ignore"):
                    u = last / speed[:, None]
                along = np.einsum("ni,ni->n", err_xy, u)
                across = u[:, 0] * err_xy[:, 1] - u[:, 1] * err_xy[:, 0]
                parts.setdefault(h_s, []).append(np.abs(np.column_stack([along, across])))
        labels = list(dict.fromkeys(label for label, _ in errors))
        print(f"\n{name}: median / p90 error of a constant-velocity prediction, m\n")
        print("| velocity | " + " | ".join(f"{h:g} s ahead" for h in a.horizons) + " |")
        print("|---|" + "---|" * len(a.horizons))
        for label in labels:
            cells = []
            for h in a.horizons:
                e = np.concatenate(errors[(label, h)])
                cells.append(f"{np.median(e):.2f} / {np.quantile(e, 0.9):.2f}")
            print(f"| {label} | " + " | ".join(cells) + " |")
        if a.by_speed:
            print(f"\n{name}: `last step` error by speed, median / p90 (samples), m\n")
            print("| speed, m/s | " + " | ".join(f"{h:g} s ahead" for h in a.horizons) + " |")
            print("|---|" + "---|" * len(a.horizons))
            for lo, hi in itertools.pairwise(SPEED_BINS):
                cells = []
                for h in a.horizons:
                    e = np.concatenate(errors[("last step", h)])
                    v = np.concatenate(speeds[h])
                    sel = e[(v >= lo) & (v < hi)]
                    median, p90 = (np.median(sel), np.quantile(sel, 0.9)) if len(sel) else (0, 0)
                    cells.append(f"{median:.2f} / {p90:.2f} ({len(sel)})")
                print(f"| {lo:g}-{hi:g} | " + " | ".join(cells) + " |")
        if a.along_across:
            print(
                f"\n{name}: `last step` error along / across the direction of motion, "
                "median / p90 (samples), m\n"
            )
            print("| speed, m/s | " + " | ".join(f"{h:g} s ahead" for h in a.horizons) + " |")
            print("|---|" + "---|" * len(a.horizons))
            for lo, hi in itertools.pairwise(SPEED_BINS[1:]):
                cells = []
                for h in a.horizons:
                    v = np.concatenate(speeds[h])
                    sel = np.concatenate(parts[h])[(v >= lo) & (v < hi)]
                    if len(sel) == 0:
                        cells.append("-")
                        continue
                    med, p90 = np.median(sel, axis=0), np.quantile(sel, 0.9, axis=0)
                    cells.append(
                        f"{med[0]:.2f} / {p90[0]:.2f} along, {med[1]:.2f} / {p90[1]:.2f} across"
                        f" ({len(sel)})"
                    )
                print(f"| {lo:g}-{hi:g} | " + " | ".join(cells) + " |")
        if a.social_force:
            print(f"\n{name}: social-force prediction, median / p90 error, m\n")
            print("| A, B | " + " | ".join(f"{h:g} s ahead" for h in a.horizons) + " |")
            print("|---|" + "---|" * len(a.horizons))
            at = positions_by_step(name, a.dt)
            for strength, range_m in forces:
                sf = social_force_errors(at, a.dt, a.horizons, strength, range_m, a.tau)
                cells = [f"{np.median(sf[h]):.2f} / {np.quantile(sf[h], 0.9):.2f}" for h in sf]
                print(f"| {strength:g}, {range_m:g} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
