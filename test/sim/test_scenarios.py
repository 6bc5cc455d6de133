"""Scenario presets match the paper and reject bad parameters."""

from __future__ import annotations

import pytest

from hdagap_sim.scenarios import SCENARIOS, get_scenario


def test_paper_presets_match_the_digest():
    for name, agents in (("paper-20", 20), ("paper-50", 50)):
        s = get_scenario(name)
        assert s.n_agents == agents
        assert s.dt_s == 0.1 and s.max_steps == 3500
        assert s.agent_radius_m == 0.05 and s.collision_distance_m == 0.05
        assert (s.speed_min_mps, s.speed_max_mps) == (0.005, 0.02)
        assert (s.sensor_range_m, s.range_noise_sigma_m, s.n_beams) == (0.2, 0.01, 360)
        assert s.start_xy_m == (0.0, -1.0)
        assert s.goal_xy_m == pytest.approx((0.35, 0.95))
        assert s.in_goal(0.35, 0.95) and not s.in_goal(0.0, 0.0)
        assert s.v_max_mps == 0.02


def test_overrides_apply_and_none_is_ignored():
    s = get_scenario("paper-20", n_agents=7, range_noise_sigma_m=None)
    assert s.n_agents == 7 and s.range_noise_sigma_m == 0.01
    holo = get_scenario("paper-20", robot_model="holonomic")
    assert holo.accel_max_mps2 == 0.4  # the authors' velocity change of 0.04 m/s per step


def test_bad_input_names_the_parameter():
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        get_scenario("nope")
    with pytest.raises(ValueError, match="n_agents"):
        get_scenario("paper-20", n_agents=-1)
    with pytest.raises(ValueError, match="speed_min_mps"):
        get_scenario("paper-20", speed_min_mps=0.1)
    with pytest.raises(ValueError, match="unknown scenario parameter"):
        get_scenario("paper-20", colour="red")
    assert set(SCENARIOS) >= {"paper-20", "paper-50"}


def test_real_crowd_presets_are_human_scale_and_paper_100_is_paper_50_with_more_agents():
    for name in ("eth", "hotel"):
        s = get_scenario(name)
        assert s.crowd == name and s.stack_profile == "human"
        assert (s.agent_radius_m, s.collision_distance_m) == (0.3, 0.5)  # robot radius 0.2 m
        assert (s.sensor_range_m, s.range_noise_sigma_m, s.n_beams) == (8.0, 0.02, 360)
        assert s.v_max_mps == 1.0 and s.mirror_crossing
        assert not s.in_goal(*s.start_xy_m) and s.in_goal(*s.goal_xy_m)
    p100, p50 = get_scenario("paper-100"), get_scenario("paper-50")
    assert p100.n_agents == 100
    assert p100.with_overrides(name="paper-50", n_agents=50) == p50
    with pytest.raises(ValueError, match="crowd"):
        get_scenario("paper-20", crowd="zara")
    with pytest.raises(ValueError, match="stack_profile"):
        get_scenario("paper-20", stack_profile="giant")
