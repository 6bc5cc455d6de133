#!/usr/bin/env python
"""What a SIGKILL of the recorder loses, measured on the real graph (not a CI test).

    nice python scripts/recorder_kill.py --trials 5 --rate 10 --seed 0

Each trial runs ``python -m hdagap_bringup run --rate R --record RUN.mcap`` and, beside it, a
second recorder (the reference, never killed) on the same ROS domain; at a random time
(uniform in ``--kill-after`` seconds after the first ``/clock``) it SIGKILLs the graph's
recorder, lets the orchestrator stop the rest, and compares: a message is lost if the reference
received it before the kill and the killed recording, read as it was left (no footer, no summary,
up to its last complete chunk), does not hold it. It also reports the chunks of the reference
(which has the recorder's default chunking): their uncompressed size and the time they span.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from hdagap_bringup.mcap_io import Recording
from hdagap_bringup.orchestrator import free_domain_id


def recorder_pid(parent: int) -> int | None:
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            argv = (entry / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == parent and b"hdagap_bringup.recorder" in argv:
            return int(entry.name)
    return None


def trial(index: int, args: argparse.Namespace, work: Path, rng: random.Random) -> dict[str, float]:
    folder = work / f"trial{index}"
    folder.mkdir()
    with free_domain_id() as domain:
        env = {
            **os.environ,
            "ROS_DOMAIN_ID": str(domain),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
            "ROS_LOG_DIR": str(folder / "ros"),
        }
        reference = subprocess.Popen(
            [sys.executable, "-m", "hdagap_bringup.recorder", "--output", str(folder / "ref.mcap")],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        time.sleep(3.0)  # the reference's subscriptions are up before the run starts
        run = subprocess.Popen(
            [sys.executable, "-m", "hdagap_bringup", "run", "--rate", str(args.rate),
             "--seed", str(args.seed + index), "--record", str(folder / "run" / "run.mcap"),
             "--no-status"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        run_mcap = folder / "run" / "run.mcap"
        while run.poll() is None and not (
            run_mcap.exists() and Recording(run_mcap).message_counts.get("/clock")
        ):
            time.sleep(0.2)  # the first chunk (<= 1 s after the first step) is on disk
        delay = rng.uniform(*args.kill_after)
        time.sleep(delay)
        pid = recorder_pid(run.pid)
        killed_ns = time.time_ns()
        if pid is None or run.poll() is not None:
            raise RuntimeError(f"trial {index}: the run ended before the kill")
        os.kill(pid, signal.SIGKILL)
        run.communicate(timeout=120)
        time.sleep(0.5)
        reference.send_signal(signal.SIGINT)
        reference.wait(timeout=30)
    killed = Recording(run_mcap)
    kept = {(m.topic, m.data) for m in killed.messages()}
    before = [m for m in Recording(folder / "ref.mcap").messages() if m.log_time_ns < killed_ns]
    lost = [m for m in before if (m.topic, m.data) not in kept]
    lost_s = (killed_ns - min(m.log_time_ns for m in lost)) / 1e9 if lost else 0.0
    with (folder / "ref.mcap").open("rb") as stream:
        summary = make_reader(stream).get_summary()
    chunks = summary.chunk_indexes if summary else []
    print(
        f"trial {index}: killed {delay:.1f} s after the first chunk; run exit {run.returncode}; "
        f"unclosed file complete={killed.complete}, {len(kept)} messages kept, "
        f"{len(lost)} of {len(before)} lost, the last {lost_s:.2f} s"
    )
    return {
        "lost": len(lost),
        "before": len(before),
        "lost_s": lost_s,
        "chunk_kib": float(np.median([c.uncompressed_size for c in chunks]) / 1024),
        "chunk_s": float(
            np.median([(c.message_end_time - c.message_start_time) / 1e9 for c in chunks])
        ),
        "chunks": len(chunks),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--rate", type=float, default=10.0, help="the run's real-time factor")
    parser.add_argument("--seed", type=int, default=0, help="run seeds and the kill times")
    parser.add_argument(
        "--kill-after", type=float, nargs=2, default=(1.0, 8.0), metavar=("MIN", "MAX")
    )
    args = parser.parse_args()
    rng = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="hdagap-recorder-kill-"))
    results = [trial(i, args, work, rng) for i in range(args.trials)]
    lost = [r["lost"] for r in results]
    print(
        f"{args.trials} SIGKILLs at x{args.rate:g}: lost messages median {np.median(lost):.0f}, "
        f"max {max(lost)}; lost time median {np.median([r['lost_s'] for r in results]):.2f} s, "
        f"max {max(r['lost_s'] for r in results):.2f} s (wall); reference chunks: median "
        f"{np.median([r['chunk_kib'] for r in results]):.0f} KiB uncompressed spanning "
        f"{np.median([r['chunk_s'] for r in results]):.2f} s of log time; files in {work}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
