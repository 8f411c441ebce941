"""The base-policy rollout (policy=rollout) on the real OpenDSS cases: never below its base, scenario by
scenario; one candidate is the base itself; end to end through task=evaluate."""

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from marl_restore.config import compose
from marl_restore.env import sampler
from marl_restore.errors import ConfigError
from marl_restore.grid.scenario import ScenarioSampler, draw_scenario
from marl_restore.policies import GREEDY_PLANS, execute_plan
from marl_restore.policies.rollout import rollout_plan
from marl_restore.tasks.evaluate import evaluate_task

RANDOM = ScenarioSampler(der_available=(0.4, 1.0), load_scale=(0.8, 1.3), priority_probability=0.3,
                         priority_weight=(2.0, 5.0), stuck_open=0.1, faulted=0.05, seed=5)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(index=st.integers(0, 10_000), base=st.sampled_from(sorted(GREEDY_PLANS)), candidates=st.integers(2, 8))
def test_the_rollout_never_restores_less_than_its_base(shared_grid, index, base, candidates):
    grid = shared_grid("ieee13")
    draw_scenario(grid, RANDOM, index)
    own = GREEDY_PLANS[base](grid)
    plan = rollout_plan(grid, candidates=candidates, base=base)
    assert plan["restored_weighted"] >= own["restored_weighted"] - 1e-9
    executed = execute_plan(grid, plan["sequence"])  # fresh solves: every state of the plan holds
    assert executed["rejected"] == 0 and executed["restored_weighted"] == pytest.approx(plan["restored_weighted"])


@pytest.mark.parametrize("base", sorted(GREEDY_PLANS))
def test_one_candidate_is_exactly_the_base(shared_grid, base):
    grid = shared_grid("ieee13")
    for index in range(4):
        draw_scenario(grid, RANDOM, index)
        own, plan = GREEDY_PLANS[base](grid), rollout_plan(grid, candidates=1, base=base)
        assert plan["sequence"] == own["sequence"] and plan["restored_weighted"] == own["restored_weighted"]


def test_the_rollout_recovers_what_the_per_kw_greedy_gives_up(shared_grid):
    """IEEE123 test scenario 0 of scenario=random: the per-kW greedy fills pv1's worst phase with ordinary
    load before a heavy priority lateral; rolling it out scores taking that lateral first."""
    grid = shared_grid("ieee123")
    grid.set_scenario(draw_scenario(grid, sampler(compose(["feeder=ieee123", "scenario=random"]), "test", 0), 0))
    own, plan = GREEDY_PLANS["greedy"](grid), rollout_plan(grid, candidates=4, base="greedy")
    assert plan["restored_weighted"] > 1.2 * own["restored_weighted"]
    assert plan["power_flows"] >= 0 and plan["checks"] > own["checks"]


def test_a_base_the_rollout_cannot_complete_is_refused():
    with pytest.raises(ConfigError, match="rollout.base"):
        compose(["task=evaluate", "policy=rollout", "rollout.base=milp"])
    with pytest.raises(ConfigError, match="rollout.candidates"):
        compose(["task=evaluate", "policy=rollout", "rollout.candidates=0"])


def test_evaluate_runs_the_rollout_on_three_scenarios(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = evaluate_task(compose(["task=evaluate", "scenario=random", "policy=rollout", "scenarios.count=3",
                                 "rollout.candidates=4"]))
    assert out["policy_kind"] == "rollout" and out["scenarios"] == 3
    assert out["violations"] == 0 and out["rejected"] == 0 and 0 <= out["mean_gap"] <= out["worst_gap"]
    for row in out["per_scenario"]:
        assert row["restored_weighted"] <= row["optimum_weighted"] + 1e-6 and row["power_flows"] >= 0
        assert row["decision_seconds"] > 0 and row["optimum_status"] == "optimal"
    assert len((tmp_path / "scenarios.csv").read_text().splitlines()) == 4
