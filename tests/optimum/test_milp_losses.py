"""The MILP's loss bound is a relaxation: on OpenDSS-feasible states (greedy answers, optima, random
states, scenarios) the quadratic bound on series losses never exceeds the engine's losses, so the
loss rows cut off no feasible state; optima are the ones found before the bound existed."""

import numpy as np
import pytest

from marl_restore.grid import RestorationGrid
from marl_restore.grid.scenario import Scenario, ScenarioSampler, draw_scenario
from marl_restore.optimum.milp import read_network, solve_milp
from marl_restore.policies import greedy_plan


def loss_bound(grid, net, state) -> float:
    """psi(state): sum over loss groups of r_g x (kW its downstream energized loads draw)^2, plus the
    energized sections' transformer no-load kW."""
    energized = list(grid.energized_sections(state))
    on = np.isin(grid.load_section, energized)
    kw = grid.load_rated_kw * on
    total = float(net.core_loss[energized, 0].sum())
    for groups in net.losses:
        cum = np.concatenate([[0.0], np.cumsum(kw[groups.order])])
        flow = cum[groups.end] - cum[groups.start]
        total += float((groups.r * flow * flow).sum())
    return total


def feasible_states(grid, extra, count=40, seed=0):
    rng = np.random.default_rng(seed)
    states = list(extra)
    for _ in range(count):
        states.append(tuple(int(v) for v in rng.random(len(grid.breaker_names)) < rng.uniform(0.2, 1.0)))
    return [s for s in states if grid.is_feasible(s)]


@pytest.mark.parametrize("coupling", ["isolated", "networked"])
def test_loss_bound_never_exceeds_opendss_losses(coupling):
    grid = RestorationGrid("ieee123", coupling=coupling)
    sampler = ScenarioSampler(der_available=(0.5, 1.0), load_scale=(0.8, 1.2), priority_probability=0.1,
                              priority_weight=(2.0, 5.0), stuck_open=0.05, faulted=0.03, split="test")
    net = read_network(grid)
    assert sum(len(g.start) for g in net.losses) > 0
    checked, bound_total, loss_total = 0, 0.0, 0.0
    for index in (None, 0, 1):
        scenario = Scenario() if index is None else draw_scenario(grid, sampler, index)
        grid.set_scenario(scenario)
        extra = [tuple(greedy_plan(grid)["state"])]
        if coupling == "isolated":
            extra.append(solve_milp(grid, net=net)["best"].state)
        for state in feasible_states(grid, extra, seed=index or 0):
            result = grid.evaluate(state)
            bound = loss_bound(grid, net, state)
            assert bound <= result.losses_kw + 1e-9, (scenario.name, state, bound, result.losses_kw)
            checked, bound_total, loss_total = checked + 1, bound_total + bound, loss_total + result.losses_kw
    grid.set_scenario(Scenario())
    assert checked >= 10 and bound_total > 0.2 * loss_total  # a bound that bites, not zero


@pytest.mark.parametrize("der_rating,expected", [("per_phase", 5245.0), ("total", 5525.0)])
def test_ieee123_isolated_optimum_unchanged_by_the_loss_bound(der_rating, expected):
    grid = RestorationGrid("ieee123", coupling="isolated", der_rating=der_rating)
    found = solve_milp(grid)  # the optima proven before the loss bound (same code, bound rows left out)
    assert found["status"] == "optimal" and found["cuts_consistent"]
    assert found["best"].restored_weighted == pytest.approx(expected)
    assert found["upper_bound_weighted"] == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize("coupling", ["isolated", "networked"])
def test_reference_phase_disc_holds_every_feasible_state(coupling):
    """Row 6 for the reference unit: each phase's apparent power at its Vsource terminal stays within
    the source-EMF disc (EMF plus the drop on the source impedance, times the rated current), on
    feasible states of scenarios; and the disc is tight: some state comes within 10 % of it."""
    grid = RestorationGrid("ieee123", coupling=coupling)
    sampler = ScenarioSampler(der_available=(0.5, 1.0), load_scale=(0.8, 1.2), split="test")
    net = read_network(grid)
    closest = 0.0
    for index in (None, 0, 1):
        grid.set_scenario(Scenario() if index is None else draw_scenario(grid, sampler, index))
        radius = net.scenario().der_source_phase_kva
        for state in feasible_states(grid, [tuple(greedy_plan(grid)["state"])], seed=index or 0):
            grid.evaluate_fresh(state)  # the engine now holds this state's solution
            for island in net.islands:
                ref = island.reference
                if not set(grid.energized_sections(state)) & set(island.core):
                    continue
                grid.dss.Circuit.SetActiveElement(f"vsource.{grid.der_names[ref]}_gfm")
                powers = np.asarray(grid.dss.CktElement.Powers()[:6])
                s_phase = np.abs(powers[0::2] + 1j * powers[1::2])
                assert s_phase.max() <= radius[ref] + 1e-9, (coupling, index, state, s_phase, radius[ref])
                closest = max(closest, s_phase.max() / radius[ref])
    grid.set_scenario(Scenario())
    assert closest > 0.9, closest


@pytest.mark.slow  # IEEE8500 greedy plans and solves
def test_transformer_losses_in_the_bound_hold_on_ieee8500(shared_grid):
    """IEEE8500's service transformers (core kW at v_min, winding copper) take the bound from about a
    third of the engine's losses to about two thirds, and never above them: greedy answers and feasible
    parts of them, in the base case and two test scenarios."""
    grid = shared_grid("ieee8500", coupling="networked")
    sampler = ScenarioSampler(der_available=(0.5, 1.0), load_scale=(0.8, 1.2), split="test")
    net = read_network(grid)
    assert net.core_loss[:, 0].sum() > 20.0 and net.core_loss[:, 1].sum() > 50.0  # 549 service units, 0.2 % / 0.5 % of kVA
    checked, bound_total, loss_total = 0, 0.0, 0.0
    for index in (None, 0, 1):
        grid.set_scenario(Scenario() if index is None else draw_scenario(grid, sampler, index))
        greedy = np.array(greedy_plan(grid)["state"])
        rng = np.random.default_rng(index or 0)  # random states rarely fit IEEE8500: parts of the greedy's
        parts = [tuple(int(v) for v in greedy * (rng.random(len(greedy)) < keep)) for keep in (0.3, 0.6, 0.9)]
        for state in [s for s in [tuple(greedy), *parts] if grid.is_feasible(s)]:
            result = grid.evaluate(state)
            bound = loss_bound(grid, net, state)
            assert bound <= result.losses_kw + 1e-9, (index, state, bound, result.losses_kw)
            checked, bound_total, loss_total = checked + 1, bound_total + bound, loss_total + result.losses_kw
    grid.set_scenario(Scenario())
    assert checked >= 8 and bound_total > 0.6 * loss_total, (checked, bound_total, loss_total)
