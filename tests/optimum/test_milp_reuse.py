"""The MILP built once per grid and reused across scenarios, warm-started from the greedy
(ScenarioOptima), gives the fresh cold solve's answer: same status, same optimum, a valid bound."""

import pytest

from marl_restore.grid.scenario import ScenarioSampler, draw_scenario
from marl_restore.optimum import ScenarioOptima, solve_optimum
from marl_restore.optimum.milp import solve_milp
from marl_restore.policies import greedy_plan

RANDOM = ScenarioSampler(der_available=(0.5, 1.0), load_scale=(0.8, 1.2), priority_probability=0.1,
                         priority_weight=(2.0, 5.0), stuck_open=0.05, faulted=0.03, seed=0, split="test")


@pytest.mark.parametrize("name, coupling, indices", [("ieee13", "networked", range(4)),
                                                     ("ieee123", "networked", (0, 4, 7, 9))])
def test_reused_warm_started_milp_equals_the_fresh_cold_one(shared_grid, name, coupling, indices):
    grid = shared_grid(name, coupling=coupling)
    optima = ScenarioOptima(grid, use_cache=False, method="milp", warm_start=lambda g: greedy_plan(g)["state"])
    for index in indices:
        scenario = draw_scenario(grid, RANDOM, index)
        fresh = solve_optimum(grid, use_cache=False, method="milp")
        grid.set_scenario(scenario)
        reused = optima()
        assert reused["status"] == fresh["status"] == "optimal"
        assert reused["optimum_weighted"] == pytest.approx(fresh["optimum_weighted"], abs=1e-6)
        for a, b in ((reused, fresh), (fresh, reused)):  # each bound holds the other's answer
            assert b["optimum_weighted"] <= a["upper_bound_weighted"] + 1e-6
            assert a["upper_bound_weighted"] <= a["optimum_weighted"] * (1 + 1e-4) + 1e-6
        check = grid.evaluate_fresh(reused["optimum_state"])
        assert check.feasible and check.restored_weighted == pytest.approx(reused["optimum_weighted"], abs=1e-6)
    assert optima.models is not None and len(optima.models) == 1  # one build, reused


def test_a_warm_start_is_the_first_answer_and_never_raises_the_bound_above_a_fresh_proof(shared_grid):
    grid = shared_grid("ieee123")
    draw_scenario(grid, RANDOM, 7)
    greedy = greedy_plan(grid)
    found = solve_milp(grid, start=greedy["state"], max_rounds=1)  # one round: the answer is at least the greedy's
    assert found["best"].restored_weighted >= greedy["restored_weighted"] - 1e-6
    assert found["upper_bound_weighted"] >= found["best"].restored_weighted - 1e-6
    proven = solve_milp(grid)
    assert proven["status"] == "optimal" and found["upper_bound_weighted"] >= proven["best"].restored_weighted - 1e-6


def test_a_reused_network_re_measures_the_phase_split_per_scenario(shared_grid):
    from marl_restore.optimum.milp import read_network

    grid = shared_grid("ieee123")
    draw_scenario(grid, RANDOM, 0)
    net = read_network(grid)
    draw_scenario(grid, RANDOM, 1)
    before = net.scenario().demand_p
    net.refresh()
    after = net.scenario().demand_p
    assert abs(after - before).max() > 1.0  # kW: the load scales moved the per-phase demand
    assert after == pytest.approx(read_network(grid).scenario().demand_p, abs=1e-3)  # as a fresh read
