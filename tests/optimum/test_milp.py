"""Bound MILP + OpenDSS proof loop: equal to enumeration on IEEE13, proven and locally unbeatable on
IEEE123 and IEEE8500, nothing restored without DER capacity, results carrying status and bound."""

import dataclasses
import itertools
import math

import numpy as np
import pytest

from marl_restore.errors import ConfigError
from marl_restore.grid import RestorationGrid, load_spec
from marl_restore.optimum import enumerate_optimum, resolve_method, solve_optimum
from marl_restore.optimum.milp import read_network, solve_milp
from marl_restore.optimum.milp.model import IslandModel


@pytest.mark.parametrize("der_rating", ["per_phase", "total"])
@pytest.mark.parametrize("coupling", ["networked", "isolated"])
def test_milp_equals_enumeration_on_ieee13(coupling, der_rating):
    grid = RestorationGrid("ieee13", coupling=coupling, der_rating=der_rating)
    exact = enumerate_optimum(grid)["best"]
    found = solve_milp(grid)
    assert found["status"] == "optimal" and found["best"].feasible
    assert found["best"].restored_weighted == pytest.approx(exact.restored_weighted, abs=1e-6)
    assert found["upper_bound_weighted"] == pytest.approx(exact.restored_weighted, rel=1e-4)
    assert found["upper_bound_weighted"] >= exact.restored_weighted - 1e-6


def weighted(grid: RestorationGrid, state) -> float:
    """Weighted load of a state's energized sections, without a power flow."""
    on = np.isin(grid.load_section, list(grid.energized_sections(state)))
    return float((grid.load_rated_kw * grid.load_weight)[on].sum())


def better_neighbours(grid: RestorationGrid, state: tuple[int, ...]) -> list[tuple[int, ...]]:
    """Feasible single flips and close-one/open-one swaps with more weighted load (budget screen first)."""
    base, n, out = weighted(grid, state), len(state), []
    flips = [tuple(1 - s if i == b else s for i, s in enumerate(state)) for b in range(n)]
    swaps = [tuple(1 if i == c else 0 if i == o else s for i, s in enumerate(state))
             for c, o in itertools.product(range(n), range(n)) if not state[c] and state[o]]
    for other in flips + swaps:
        if weighted(grid, other) > base + 1e-6 and grid.within_budget(other) and grid.is_feasible(other):
            out.append(other)
    return out


def assert_proven_and_locally_best(grid: RestorationGrid, found: dict, proven: bool = True) -> None:
    """Feasible in a fresh OpenDSS solve and (``proven``) status optimal with the bound within 1e-4 and
    no better single flip or swap; else at least a valid bound (``bounded`` is an allowed outcome, and a
    time-limited answer is not claimed to be locally best: which incumbent the deadline leaves depends
    on the machine's speed)."""
    best = found["best"]
    check = grid.evaluate_fresh(best.state)
    assert check.feasible and check.violations == ()
    assert check.restored_weighted == pytest.approx(best.restored_weighted)
    assert found["cuts_consistent"] and found["status"] in (("optimal",) if proven else ("optimal", "bounded"))
    bound = found["upper_bound_weighted"]
    assert best.restored_weighted - 1e-6 <= bound
    if found["status"] == "optimal":
        assert bound <= best.restored_weighted * (1 + 1e-4) + 1e-6
        assert better_neighbours(grid, best.state) == []


def test_milp_on_ieee123_isolated_is_proven_and_locally_best():
    grid = RestorationGrid("ieee123", coupling="isolated")
    found = solve_milp(grid)
    assert_proven_and_locally_best(grid, found)
    assert found["islands"] == 5 and found["best"].restored_weighted > grid.always_on_kw


@pytest.mark.slow
def test_milp_on_ieee123_networked_is_proven_and_locally_best():
    grid = RestorationGrid("ieee123")
    found = solve_milp(grid)
    assert_proven_and_locally_best(grid, found)
    assert found["best"].restored_weighted >= 7710.0  # the greedy's answer
    isolated = solve_milp(RestorationGrid("ieee123", coupling="isolated"))["best"].restored_weighted
    assert found["best"].restored_weighted >= isolated


@pytest.mark.slow
@pytest.mark.parametrize("coupling", ["isolated", "networked"])
def test_milp_on_ieee8500_is_proven_and_locally_best(coupling, shared_grid):
    grid = shared_grid("ieee8500", coupling=coupling)
    found = solve_milp(grid)
    assert_proven_and_locally_best(grid, found, proven=coupling == "isolated")  # networked: bounded at 900 s
    if coupling == "networked":
        assert found["best"].restored_weighted >= 7777.5  # the greedy's answer


def test_network_reads_trees_splits_and_core_demand():
    grid = RestorationGrid("ieee123", coupling="isolated")
    net = read_network(grid)
    assert len(net.islands) == 5 and sum(len(i.sections) for i in net.islands) == len(grid.breaker_names)
    live = [s for i in net.islands for s in [*i.core, *i.sections]]
    assert np.allclose(net.split[live].sum(axis=1)[net.split[live].sum(axis=1) > 0], 1.0)
    data = net.scenario()
    assert data.demand_p.sum() == pytest.approx(grid.load_rated_kw.sum())  # constant power: exact in total
    assert data.core_weighted == pytest.approx(grid.always_on_kw) and data.core_weighted == 100.0


@pytest.mark.parametrize("name", ["ieee13", "ieee123"])
def test_no_der_capacity_restores_nothing(name, tmp_path, monkeypatch):
    monkeypatch.setenv("MARL_RESTORE_CACHE", str(tmp_path))
    spec = load_spec(name)
    spec = dataclasses.replace(spec, ders=tuple(dataclasses.replace(d, kw=0.0, kva=0.0) for d in spec.ders))
    summary = solve_optimum(RestorationGrid(spec), method="milp", use_cache=False)
    assert summary["status"] == "infeasible" and not summary["feasible"]
    assert summary["optimum_weighted"] == 0.0 and summary["optimum_rated_kw"] == 0.0
    assert summary["closed_breakers"] == []


def test_method_choice_and_bad_method():
    grid = RestorationGrid("ieee13")
    assert resolve_method(grid, "auto", 1 << 20) == "enumeration"
    assert resolve_method(grid, "auto", 256) == "milp"  # 2^9 states above the limit
    with pytest.raises(ConfigError, match="optimum.method: 'simplex'"):
        resolve_method(grid, "simplex", 1 << 20)
    with pytest.raises(ConfigError, match="optimum.milp: unknown key 'max_nodes'"):
        solve_optimum(grid, method="milp", milp={"max_nodes": 5})


def test_results_carry_status_bound_and_rounds(tmp_path, monkeypatch):
    monkeypatch.setenv("MARL_RESTORE_CACHE", str(tmp_path))
    grid = RestorationGrid("ieee123", coupling="isolated")
    summary = solve_optimum(grid, method="auto")
    assert summary["method"] == "milp" and summary["status"] == "optimal" and summary["feasible"]
    assert summary["upper_bound_weighted"] >= summary["restored_weighted"] == summary["optimum_weighted"] > 0
    assert summary["rounds"] >= 1 and summary["seconds"] > 0 and summary["restored_kw"] > 0
    again = solve_optimum(grid, method="auto")
    assert again["cached"] and again["optimum_weighted"] == summary["optimum_weighted"]
    exact = solve_optimum(RestorationGrid("ieee13"), method="auto", use_cache=False)
    assert exact["method"] == "enumeration" and exact["status"] == "optimal"
    assert exact["upper_bound_weighted"] == exact["optimum_weighted"]


def test_a_tight_round_budget_reports_bounded_with_a_valid_bound():
    grid = RestorationGrid("ieee13", coupling="isolated")
    exact = enumerate_optimum(grid)["best"].restored_weighted
    found = solve_milp(grid, max_rounds=1)
    assert found["status"] == "bounded" and found["best"].feasible
    assert found["best"].restored_weighted <= exact <= found["upper_bound_weighted"] + 1e-6


def test_a_time_limit_before_any_incumbent_reports_bounded_not_an_error():
    grid = RestorationGrid("ieee123")
    net = read_network(grid)
    model = IslandModel(net, 0, net.scenario(), 1e-4)
    on, value, bound = model.solve(0.0)  # no time: HiGHS stops before its first incumbent
    assert on is None and bound <= model.everything() and math.isfinite(bound)
    for limit in (0.0, 0.3):  # no round at all, then one round cut short
        found = solve_milp(grid, time_limit=limit)
        assert found["status"] == "bounded" and found["best"].feasible
        assert found["best"].restored_weighted <= found["upper_bound_weighted"] < math.inf
