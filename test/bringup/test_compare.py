"""Rate intervals and the paired comparison of benchmark reports (``hdagap_bringup.compare``)."""

from __future__ import annotations

import json
import math

import pytest

from hdagap_bringup.cli import main
from hdagap_bringup.compare import (
    block_interval,
    compare_reports,
    format_comparison,
    load_side,
    mcnemar_p,
    rate_interval,
)

Z95 = 1.959963984540054


def wilson(k: int, n: int) -> tuple[float, float]:
    """The Wilson score interval from its formula (Wilson 1927)."""
    p = k / n
    centre = (p + Z95**2 / (2 * n)) / (1 + Z95**2 / n)
    half = Z95 / (1 + Z95**2 / n) * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n**2))
    return centre - half, centre + half


@pytest.mark.parametrize(("k", "n"), [(95, 100), (63, 100), (1, 100), (381, 400), (2, 3)])
def test_rate_interval_is_the_wilson_interval(k, n):
    low, high = rate_interval(k, n)
    assert (low, high) == pytest.approx(wilson(k, n), abs=1e-4)
    assert low < k / n < high


def test_rate_interval_edges_and_bad_input():
    assert rate_interval(0, 0) is None
    low, high = rate_interval(0, 100)
    assert low == 0 and 0.03 < high < 0.04  # no failures in 100 still allows up to 3.7 %
    assert rate_interval(100, 100)[1] == 1
    with pytest.raises(ValueError, match="outside"):
        rate_interval(5, 4)


def test_block_interval_widens_with_episodes_that_fail_together():
    # 200 episodes in 20 blocks of 10 (one start per second); 5 blocks fail in every episode.
    starts = [float(t) for t in range(200)]
    failed = [(t // 10) % 4 == 0 for t in range(200)]
    wilson = rate_interval(sum(failed), 200)
    clustered = block_interval(starts, failed, block_s=10.0)
    assert clustered[0] < 0.25 < clustered[1]
    assert clustered[1] - clustered[0] > 2 * (wilson[1] - wilson[0])
    # With every episode its own block it is the ordinary bootstrap, about as wide as Wilson's.
    alone = block_interval(starts, failed, block_s=0.5)
    assert alone[1] - alone[0] == pytest.approx(wilson[1] - wilson[0], rel=0.25)
    # Seeded, and nothing to resample in one block.
    assert block_interval(starts, failed, block_s=10.0) == clustered
    assert block_interval(starts, failed, block_s=1000.0) is None
    assert block_interval([], []) is None
    assert block_interval(starts, [0.0] * 200, block_s=10.0) == [0.0, 0.0]
    with pytest.raises(ValueError, match="start times"):
        block_interval(starts, failed[:-1])
    with pytest.raises(ValueError, match="block_s"):
        block_interval(starts, failed, block_s=0.0)


def test_mcnemar_is_the_exact_sign_test_of_the_changed_episodes():
    assert mcnemar_p(0, 0) == 1.0
    assert mcnemar_p(10, 0) == pytest.approx(2 * 0.5**10)
    assert mcnemar_p(3, 7) == pytest.approx(mcnemar_p(7, 3))
    assert mcnemar_p(6, 5) == 1.0
    # 22 gained against 16 lost is well within chance; 30 against 8 is not.
    assert mcnemar_p(22, 16) > 0.4 and mcnemar_p(30, 8) < 0.001


def _report(path, outcomes, *, seed=0, scenario="eth", mode="full", simd=("X86_V3",)):
    per_episode = [
        {"index": i, "seed": 1000 * seed + i, "outcome": o, "steps": 10, "failure_mode": None}
        for i, o in enumerate(outcomes)
    ]
    document = {
        "scenario": scenario,
        "scenario_params": {"n_agents": 0},
        "seed": seed,
        "machine": {"processor": "cpu", "numpy": "2", "numpy_simd": list(simd)},
        "mode": mode,
        "per_episode": per_episode,
    }
    path.write_text(json.dumps(document))
    return path


S, C, T = "success", "collision", "timeout"


def test_paired_comparison_counts_every_change_per_episode(tmp_path):
    before = [
        _report(tmp_path / "b0.json", [S, S, C, T, S]),
        _report(tmp_path / "b1.json", [C, S], seed=1),
    ]
    after = [
        _report(tmp_path / "a0.json", [S, C, S, S, S]),
        _report(tmp_path / "a1.json", [S, S], seed=1),
    ]
    result = compare_reports(load_side(before), load_side(after))
    assert result["episodes"] == 7 and result["report_seeds"] == [0, 1]
    assert result["transitions"][S] == {S: 3, C: 1, T: 0}
    assert result["transitions"][C] == {S: 2, C: 0, T: 0}
    assert result["transitions"][T] == {S: 1, C: 0, T: 0}
    success = result["tests"][S]
    assert success["gained"] == ["0#2", "0#3", "1#0"] and success["lost"] == ["0#1"]
    assert success["net"] == 2 and success["p_value"] == pytest.approx(mcnemar_p(3, 1), abs=1e-4)
    assert result["tests"][C]["gained"] == ["0#1"] and result["tests"][C]["lost"] == ["0#2", "1#0"]
    assert result["before"]["success_rate"] == pytest.approx(4 / 7)
    assert result["after"]["success_rate"] == pytest.approx(6 / 7)
    assert result["notes"] == []


def test_reports_of_other_episodes_are_refused(tmp_path):
    b = load_side([_report(tmp_path / "b.json", [S, S, S])])
    with pytest.raises(ValueError, match="one side only"):
        compare_reports(b, load_side([_report(tmp_path / "a.json", [S, S])]))
    with pytest.raises(ValueError, match="one side only"):
        compare_reports(b, load_side([_report(tmp_path / "c.json", [S, S, S], seed=1)]))
    with pytest.raises(ValueError, match="scenario"):
        compare_reports(b, load_side([_report(tmp_path / "d.json", [S, S, S], scenario="hotel")]))
    with pytest.raises(ValueError, match="two reports"):
        load_side([tmp_path / "b.json", tmp_path / "b.json"])
    other = json.loads((tmp_path / "b.json").read_text())
    other.update(seed=3, scenario_params={"n_agents": 5})
    other["per_episode"] = [{**e, "seed": e["seed"] + 3000} for e in other["per_episode"]]
    (tmp_path / "f.json").write_text(json.dumps(other))
    with pytest.raises(ValueError, match="other scenario parameters"):
        load_side([tmp_path / "b.json", tmp_path / "f.json"])
    with pytest.raises(ValueError, match="one scenario and policy"):
        load_side([tmp_path / "b.json", _report(tmp_path / "e.json", [S], seed=2, mode="sgap")])


def test_a_multi_policy_report_needs_the_policy_named(tmp_path):
    path = tmp_path / "all.json"
    one = json.loads(_report(tmp_path / "x.json", [S, C]).read_text())
    document = {k: one[k] for k in ("scenario", "scenario_params", "seed", "machine")}
    document["modes"] = {
        "ssa_only": {"per_episode": one["per_episode"]},
        "full": {"per_episode": [{**e, "outcome": S} for e in one["per_episode"]]},
    }
    path.write_text(json.dumps(document))
    with pytest.raises(ValueError, match="holds modes ssa_only, full"):
        load_side([path])
    with pytest.raises(ValueError, match="no mode 'orca'"):
        load_side([path], "orca")
    summary_only = tmp_path / "summary.json"
    summary_only.write_text(json.dumps({**document, "modes": {"full": {"success_rate": 1.0}}}))
    with pytest.raises(ValueError, match="no per_episode"):
        load_side([summary_only], "full")
    result = compare_reports(load_side([path], "ssa_only"), load_side([path], "full"))
    assert result["before"]["policy"] == "ssa_only" and result["tests"][S]["gained"] == ["0#1"]


def test_reports_from_different_machines_are_compared_with_a_note(tmp_path):
    b = load_side([_report(tmp_path / "b.json", [S, C])])
    a = load_side([_report(tmp_path / "a.json", [S, S], simd=("X86_V3", "X86_V4"))])
    assert any("different machines" in n for n in compare_reports(b, a)["notes"])


def test_a_report_that_does_not_name_its_machine_gets_its_own_note(tmp_path):
    # Reports written before the machine's CPU and SIMD kernels were recorded: the machines
    # cannot be told apart, which is not the same as knowing they differ.
    old = _report(tmp_path / "old.json", [S, C])
    document = json.loads(old.read_text())
    document["machine"] = {"python": "3.11.7", "cpus": 2}
    old.write_text(json.dumps(document))
    new = _report(tmp_path / "new.json", [S, S])
    notes = compare_reports(load_side([old]), load_side([new]))["notes"]
    assert any("does not name its CPU" in n for n in notes)
    assert not any("different machines" in n for n in notes)
    same = compare_reports(load_side([new]), load_side([_report(tmp_path / "n2.json", [S, C])]))
    assert same["notes"] == []


def test_a_recorded_crowd_comparison_counts_the_people_hit_on_each_side(tmp_path):
    def recorded(path, hits, seed=0):
        report = _report(path, [C if h is not None else S for h in hits], seed=seed)
        document = json.loads(report.read_text())
        for e, h in zip(document["per_episode"], hits, strict=True):
            e.update(hit_agent_id=h, recording_start_s=400.0 + 1000 * seed + 40 * e["index"])
        report.write_text(json.dumps(document))
        return report

    before = [
        recorded(tmp_path / "b0.json", [189, None, 189]),
        recorded(tmp_path / "b1.json", [None, 7], seed=1),
    ]
    after = [
        recorded(tmp_path / "a0.json", [None, None, 189]),
        recorded(tmp_path / "a1.json", [None, None], seed=1),
    ]
    result = compare_reports(load_side(before), load_side(after))
    assert result["before"]["people_hit"] == {"189": 2, "7": 1}
    assert result["after"]["people_hit"] == {"189": 1}
    assert "before 189 (2), 7; after 189." in format_comparison(result)
    # Synthetic crowds (no recording_start_s) have no such line.
    plain = compare_reports(
        load_side([_report(tmp_path / "p.json", [S, C])]),
        load_side([_report(tmp_path / "q.json", [C, C])]),
    )
    assert "people_hit" not in plain["before"] and "People hit" not in format_comparison(plain)
    assert "change_block_ci95" not in plain["tests"][S] and "blocks" not in format_comparison(plain)
    # A report from before the fields existed: only the side that has them is counted.
    old = json.loads(before[0].read_text())
    for e in old["per_episode"]:
        del e["hit_agent_id"], e["recording_start_s"]
    (tmp_path / "old.json").write_text(json.dumps(old))
    mixed = compare_reports(load_side([tmp_path / "old.json"]), load_side([after[0]]))
    assert "people_hit" not in mixed["before"]
    assert "one encounter fail together): after 189." in format_comparison(mixed)
    # The block intervals: each side's, and the change's, from the paired episodes' starts
    # (the old side's taken from the new side's records of the same episodes).
    assert "success_block_ci95" in mixed["before"] and "change_block_ci95" in mixed["tests"][C]
    lo, hi = result["tests"][S]["change_block_ci95"]
    assert 0 <= lo <= hi <= 1 and hi > 0
    same = compare_reports(load_side(before), load_side(before))
    assert same["tests"][C]["change_block_ci95"] == [0.0, 0.0]
    assert "Resampling 30 s blocks of the recording" in format_comparison(result)


def test_compare_command_prints_the_table_and_writes_json(tmp_path, capsys):
    b = _report(tmp_path / "b.json", [S, C, C, S])
    a = _report(tmp_path / "a.json", [S, S, S, S])
    out = tmp_path / "cmp.json"
    assert main(["compare", "--before", str(b), "--after", str(a), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| success | 50.0 % [15.0, 85.0] | 100.0 % [51.0, 100.0] | 2 | 0 | 0.5 |" in printed
    assert "Became successes: 0#1, 0#2." in printed
    assert json.loads(out.read_text())["tests"]["collision"]["lost"] == ["0#1", "0#2"]
    assert main(["compare", "--before", str(b), "--after", str(tmp_path / "none.json")]) == 2
    assert "cannot read" in capsys.readouterr().err
