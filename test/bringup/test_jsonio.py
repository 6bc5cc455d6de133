"""The simulator's run result round-trips through strict JSON with its infinite clearance."""

import math

import pytest

from hdagap_bringup.jsonio import read_run_result, strict_json


def test_a_result_nobody_came_near_is_strict_json_and_reads_back_infinite(
    tmp_path, strict_json_loads
):
    # An eth episode in which no person comes near the robot: its closest clearance is infinite.
    result = {"outcome": "success", "steps": 96, "min_clearance_m": math.inf, "latency_s": []}
    path = tmp_path / "result.json"
    path.write_text(strict_json(result))

    assert strict_json_loads(path.read_text())["min_clearance_m"] is None
    assert read_run_result(path) == result


def test_a_finite_clearance_reads_back_unchanged(tmp_path):
    result = {"outcome": "collision", "steps": 40, "min_clearance_m": -0.012}
    path = tmp_path / "result.json"
    path.write_text(strict_json(result))
    assert read_run_result(path) == result


def test_an_unreadable_result_raises_what_the_orchestrator_catches(tmp_path):
    path = tmp_path / "result.json"
    with pytest.raises(OSError):
        read_run_result(path)
    path.write_text('{"outcome": "succ')
    with pytest.raises(ValueError):
        read_run_result(path)
