"""Outage scenarios on the real OpenDSS cases: seeded draws, disjoint splits, and the grid's active
scenario in every power flow, screen and cache."""

import dataclasses
import itertools

import numpy as np
import pytest

from marl_restore.grid import RestorationGrid
from marl_restore.grid.scenario import Scenario, ScenarioSampler, draw_scenario

SAMPLER = ScenarioSampler(der_available=(0.5, 1.0), load_scale=(0.8, 1.2), priority_probability=0.3,
                          priority_weight=(2.0, 5.0), stuck_open=0.1, faulted=0.05, seed=7)


@pytest.fixture(scope="module")
def grid(shared_grid):
    return shared_grid("ieee123")


def test_draws_are_seeded_reproducible_and_feasible_at_the_start(grid):
    first = [draw_scenario(grid, SAMPLER, i) for i in range(5)]
    again = [draw_scenario(grid, SAMPLER, i) for i in range(5)]
    assert first == again and len({s.key for s in first}) == 5
    other = [draw_scenario(grid, dataclasses.replace(SAMPLER, seed=8), i) for i in range(5)]
    assert all(a.key != b.key for a, b in zip(first, other))
    for scenario in first:
        grid.set_scenario(scenario)
        assert grid.evaluate_fresh(grid.post_outage_state).feasible
        assert all(0.5 <= a <= 1.0 for a in scenario.der_available)
        assert all(0.8 <= s <= 1.2 for s in scenario.load_scale)
    grid.set_scenario(Scenario())


def test_train_and_test_splits_never_share_a_scenario(grid):
    train = {draw_scenario(grid, SAMPLER, i).key for i in range(40)}
    test = {draw_scenario(grid, dataclasses.replace(SAMPLER, split="test"), i).key for i in range(40)}
    assert not train & test
    grid.set_scenario(Scenario())


def test_the_active_scenario_is_what_opendss_solves(grid):
    base = grid.evaluate_fresh((1,) * len(grid.breaker_names))
    scenario = Scenario(load_scale=tuple([1.1] * len(grid.load_names)),
                        der_available=tuple([0.6] * len(grid.der_names)))
    grid.set_scenario(scenario)
    try:
        name = grid.load_names[0]
        grid.dss.Loads.Name(name)
        assert grid.dss.Loads.kW() == pytest.approx(1.1 * grid.base_load_kw[0])
        assert grid.available_kw == pytest.approx(0.6 * 2400.0)
        scaled = grid.evaluate_fresh((1,) * len(grid.breaker_names))
        assert scaled.restored_rated_kw == pytest.approx(1.1 * base.restored_rated_kw)
        # the budget screen and the caches follow the scenario: a state fine in the base case is over budget
        state = tuple(int(x) for x in greedy_state(grid, Scenario()))
        grid.set_scenario(scenario)
        assert grid.over_budget(state) and not grid.is_feasible(state)
    finally:
        grid.set_scenario(Scenario())
    assert grid.is_feasible(state) and grid.evaluate(state).feasible
    assert grid.evaluate_fresh((1,) * len(grid.breaker_names)).restored_rated_kw == pytest.approx(base.restored_rated_kw)


def greedy_state(grid, scenario):
    from marl_restore.policies import greedy_plan

    grid.set_scenario(scenario)
    return greedy_plan(grid)["state"]


def test_out_of_service_breakers_and_faulted_sections_stay_open():
    grid = RestorationGrid("ieee13")
    alone = (0, 0, 1, 0, 0, 0, 0, 0, 0)  # cb634 alone is feasible in the base case
    assert grid.is_feasible(alone)
    grid.set_scenario(Scenario(stuck_open=frozenset({2})))
    result = grid.evaluate(alone)
    assert not result.feasible and result.violations[0] == "out_of_service:cb634"
    assert not grid.within_budget(alone) and not grid.evaluate_fresh(alone).feasible
    assert grid.explain(alone)[0]["limit"] == "out_of_service:cb634"
    behind = grid.breaker_sections[6][1]  # the section behind cb671 is damaged
    grid.set_scenario(Scenario(faulted=frozenset({behind})))
    assert grid.forbidden == {6}
    states = [s for s in itertools.product((0, 1), repeat=9) if s[6]]
    assert not any(grid.is_feasible(s) for s in states)
    grid.set_scenario(Scenario())
    assert grid.is_feasible(alone) and grid.forbidden == frozenset()


def test_drawn_priorities_keep_the_critical_set_and_share_a_breaker(grid):
    scenario = draw_scenario(grid, dataclasses.replace(SAMPLER, priority_probability=1.0), 0)
    weights = np.asarray(scenario.weights)
    critical = grid.base_load_weight > 1
    assert np.array_equal(weights[critical], grid.base_load_weight[critical])
    for b in range(len(grid.breaker_names)):
        mine = weights[(grid.load_breaker == b) & ~critical]
        assert mine.size == 0 or (np.ptp(mine) == 0 and 2.0 <= mine[0] <= 5.0)
    grid.set_scenario(Scenario())
