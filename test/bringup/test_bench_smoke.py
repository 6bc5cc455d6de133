"""A few-episode benchmark: the JSON report is complete and the outcomes are reproducible."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from hdagap_bringup.bench import aggregate, markdown_table, write_json
from hdagap_bringup.cli import main
from hdagap_sim.scenarios import get_scenario

ARGS = [
    "bench",
    "--scenario",
    "paper-20",
    "--agents",
    "12",
    "--episodes",
    "3",
    "--seed",
    "7",
    "--no-progress",
]


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    one, two = out / "w1.json", out / "w2.json"
    assert main([*ARGS, "--workers", "1", "--json", str(one)]) == 0
    assert main([*ARGS, "--workers", "2", "--json", str(two)]) == 0
    return json.loads(one.read_text()), json.loads(two.read_text())


def test_report_has_the_documented_fields(reports):
    r, _ = reports
    assert r["scenario"] == "paper-20" and r["mode"] == "full" and r["episodes"] == 3
    rates = r["success_rate"] + r["collision_rate"] + r["timeout_rate"]
    assert rates == pytest.approx(1.0)
    assert r["scenario_params"]["n_agents"] == 12
    for module in ("detect_track", "uncertainty", "dagap", "cfs", "plan_total", "ssa"):
        t = r["timing_ms"][module]
        assert t["n"] > 0 and 0 < t["median"] <= t["p99"]
    assert isinstance(r["min_separation"], float)
    assert r["counters"]["plans"] > 0
    assert [e["index"] for e in r["per_episode"]] == [0, 1, 2]
    for outcome in ("success", "collision", "timeout"):
        low, high = r[f"{outcome}_ci95"]
        assert 0 <= low <= r[f"{outcome}_rate"] <= high <= 1 and high - low > 0.2  # 3 episodes
    if r["success_rate"] > 0:
        assert r["mean_steps_success"] > 0


def test_report_names_the_simd_kernels_numpy_runs_with(reports):
    # Outcomes are the same for the same command on one CPU, not across CPUs whose numpy kernels
    # differ: the report says which kernels ran, as this process sees them.
    machine = reports[0]["machine"]
    assert machine["numpy"] == np.__version__ and machine["cpus"] >= 1
    found = machine["numpy_simd"]
    if not found:
        pytest.skip("this CPU runs numpy's baseline kernels only")
    probe = "import json; from hdagap_bringup.bench import machine_description as m; "
    out = subprocess.run(
        [sys.executable, "-c", probe + "print(json.dumps(m()['numpy_simd']))"],
        env={**os.environ, "NPY_DISABLE_CPU_FEATURES": found[-1]},
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(out.stdout) == found[:-1]


def test_same_seed_same_outcomes_whatever_the_workers(reports):
    one, two = reports
    keys = ("seed", "outcome", "steps", "min_clearance_m")
    assert [{k: e[k] for k in keys} for e in one["per_episode"]] == [
        {k: e[k] for k in keys} for e in two["per_episode"]
    ]


def test_mode_all_reports_every_ablation(tmp_path):
    path = tmp_path / "all.json"
    args = [
        "bench",
        "--scenario",
        "paper-20",
        "--agents",
        "5",
        "--episodes",
        "1",
        "--seed",
        "1",
        "--no-progress",
    ]
    markdown = tmp_path / "all.md"
    assert main([*args, "--mode", "all", "--json", str(path), "--markdown", str(markdown)]) == 0
    doc = json.loads(path.read_text())
    policies = ["sgap", "dagap", "dagap_cfs", "full", "orca", "ssa_only"]
    assert list(doc["modes"]) == policies
    assert doc["modes"]["sgap"]["counters"].get("safety_modified", 0) == 0  # no SSA outside full
    for report in doc["modes"].values():
        for outcome in ("collision", "timeout"):
            classified = sum(report["failure_modes"][outcome].values())
            assert classified == round(report[f"{outcome}_rate"] * report["episodes"])
        for episode in report["per_episode"]:
            assert (episode["failure_mode"] is None) == (episode["outcome"] == "success")
    assert "orca_infeasible" in doc["modes"]["orca"]["counters"]
    assert doc["modes"]["ssa_only"]["timing_ms"]["ssa"]["n"] > 0
    lines = markdown.read_text().splitlines()[4:]
    rows = [line.split("|")[1].strip() for line in lines if line.startswith("|")]
    assert rows == policies


def test_bad_configuration_exits_2(capsys):
    assert main(["bench", "--scenario", "nope", "--episodes", "1"]) == 2
    assert "unknown scenario" in capsys.readouterr().err
    assert main(["bench", "--agents", "-3", "--episodes", "1"]) == 2


def test_json_report_comes_with_its_picture(tmp_path):
    args = ["bench", "--agents", "3", "--episodes", "1", "--seed", "2", "--no-progress"]
    assert main([*args, "--json", str(tmp_path / "r.json")]) == 0
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # beside the JSON
    assert main([*args, "--plot", str(tmp_path / "elsewhere.png")]) == 0
    assert (tmp_path / "elsewhere.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_real_crowd_bench_runs_the_human_profile_with_fov(tmp_path):
    path = tmp_path / "eth.json"
    args = ["bench", "--scenario", "eth", "--episodes", "2", "--seed", "1", "--no-progress"]
    assert main([*args, "--fov", "180", "--json", str(path)]) == 0
    r = json.loads(path.read_text())
    params = r["scenario_params"]
    assert params["crowd"] == "eth" and params["stack_profile"] == "human"
    # 180 degrees at the full scan's 1 degree increment: a beam on each edge.
    assert params["n_beams"] == 181 and params["fov_rad"] == pytest.approx(3.14159265)
    assert r["counters"]["plans"] > 0 and r["counters"]["tracker_tracker.confirmations"] > 0
    assert [e["outcome"] for e in r["per_episode"]] != [] and r["episodes"] == 2
    # A recorded crowd's episodes say where in the recording they begin.
    assert all(isinstance(e["recording_start_s"], float) for e in r["per_episode"])
    assert "people_hit" in r and "success_block_ci95" in r


def test_recorded_crowd_reports_count_people_and_resample_blocks():
    def episode(i: int, outcome: str, person: int | None) -> dict:
        return {
            "index": i,
            "seed": i,
            "outcome": outcome,
            "steps": 100,
            "time_s": 10.0,
            "min_clearance_m": -0.01 if outcome == "collision" else 0.3,
            "counters": {},
            "failure_mode": "other" if outcome == "collision" else None,
            "hit_agent_id": person,
            "recording_start_s": 40.0 * i,
        }

    episodes = [episode(i, "success", None) for i in range(8)]
    episodes += [episode(8, "collision", 189), episode(9, "collision", 189)]
    report = aggregate(episodes, {})
    assert report["people_hit"] == {"189": 2}
    assert report["collision_block_ci95"][0] <= 0.2 <= report["collision_block_ci95"][1]
    assert [e["hit_agent_id"] for e in report["per_episode"]][-2:] == [189, 189]
    table = markdown_table(get_scenario("eth"), {"full": report})
    assert "People hit (the recording's person ids" in table and "full: 189 (2)" in table
    assert "resampling 30 s blocks of the recording" in table
    # A random crowd's agent ids and starts mean nothing across episodes.
    random_crowd = [{**e, "recording_start_s": None} for e in episodes]
    report = aggregate(random_crowd, {})
    assert "people_hit" not in report and "collision_block_ci95" not in report
    assert "People hit" not in markdown_table(get_scenario("paper-20"), {"full": report})


def test_json_report_is_strict_json_with_null_for_what_is_not_finite(tmp_path, strict_json_loads):
    # An eth episode in which nobody comes near the robot has an infinite closest clearance.
    report = {
        "min_separation": float("inf"),
        "per_episode": [{"min_clearance_m": np.float64(np.inf)}, {"min_clearance_m": 0.25}],
        "timing_ms": {"ssa": {"median": np.float32(0.5), "p99": float("nan")}},
        "steps": np.int64(7),
    }
    path = tmp_path / "report.json"
    write_json(path, report)

    loaded = strict_json_loads(path.read_text())
    assert loaded == {
        "min_separation": None,
        "per_episode": [{"min_clearance_m": None}, {"min_clearance_m": 0.25}],
        "timing_ms": {"ssa": {"median": 0.5, "p99": None}},
        "steps": 7,
    }


def test_episode_index_replays_that_bench_episode(reports, capsys):
    r, _ = reports
    bench_args = [a for a in ARGS[1:] if a not in ("--episodes", "3", "--no-progress")]
    code = main(["episode", *bench_args, "--index", "2"])
    e = r["per_episode"][2]
    printed = capsys.readouterr().out
    assert f"bench --seed 7 episode 2: {e['outcome']}" in printed
    assert f"after {e['steps']} steps" in printed
    assert code == (0 if e["outcome"] == "success" else 1)
    assert main(["episode", *bench_args, "--index", "-1"]) == 2
