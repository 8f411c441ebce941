"""The SCIP branch-and-cut (optimum.milp.solver=scip) against enumeration and the HiGHS loop, and the cuts
of both against OpenDSS: no cut removes a state OpenDSS accepts."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from marl_restore.errors import ConfigError
from marl_restore.grid import RestorationGrid
from marl_restore.grid.scenario import ScenarioSampler, draw_scenario
from marl_restore.optimum import cache_key, enumerate_optimum, milp_options, solve_optimum
from marl_restore.optimum.milp import read_network, solve_milp
from marl_restore.optimum.milp.model import IslandModel
from marl_restore.optimum.milp.solve import cuts_for, island_state

RANDOM = ScenarioSampler(der_available=(0.5, 1.0), load_scale=(0.8, 1.2), priority_probability=0.1,
                         priority_weight=(2.0, 5.0), stuck_open=0.05, faulted=0.03, seed=0, split="test")


def island_part(net, k, state) -> set[int]:
    """The sections of island ``k`` that ``state`` energizes."""
    return set(net.grid.energized_sections(state)) & set(net.islands[k].sections)


@pytest.mark.parametrize("der_rating", ["per_phase", "total"])
@pytest.mark.parametrize("coupling", ["networked", "isolated"])
def test_scip_and_highs_equal_enumeration_on_ieee13(coupling, der_rating):
    grid = RestorationGrid("ieee13", coupling=coupling, der_rating=der_rating)
    exact = enumerate_optimum(grid)["best"].restored_weighted
    for solver in ("highs", "scip"):
        found = solve_milp(grid, solver=solver)
        assert found["solver"] == solver and found["status"] == "optimal", solver
        assert found["cuts_consistent"] and found["rows_consistent"]
        assert found["best"].restored_weighted == pytest.approx(exact, abs=1e-6), solver
        assert exact - 1e-6 <= found["upper_bound_weighted"] <= exact * (1 + 1e-4) + 1e-6, solver
        check = grid.evaluate_fresh(found["best"].state)
        assert check.feasible and check.restored_weighted == pytest.approx(exact, abs=1e-6)


@pytest.mark.parametrize("coupling", ["networked", "isolated"])
def test_every_cut_of_a_scip_solve_keeps_every_feasible_ieee13_state(coupling):
    """All 2^9 IEEE13 states: each one OpenDSS accepts satisfies every cut the tree added, and the
    rows with the cuts admit it (so the tree's bound covers it)."""
    grid = RestorationGrid("ieee13", coupling=coupling, der_rating="per_phase")
    found = solve_milp(grid, solver="scip")
    net, models = found["network"], found["models"]
    assert sum(len(m.cuts) for m in models) > 0  # the tree did cut (else the test is vacuous)
    feasible = [s for s in itertools.product((0, 1), repeat=len(grid.breaker_names)) if grid.is_feasible(s)]
    assert feasible
    for k, model in enumerate(models):
        for on in {frozenset(island_part(net, k, state)) for state in feasible}:
            assert model.satisfies_cuts(set(on)) and model.admits(set(on)), (sorted(on), k)
    best = max(grid.evaluate(state).restored_weighted for state in feasible)
    assert best <= found["upper_bound_weighted"] + 1e-6


def test_cuts_of_every_failing_ieee13_state_keep_every_feasible_state():
    """Exhaustive on IEEE13 (networked, per-phase limits, a random scenario): the cut every failing
    island state earns (cover or no-good) is satisfied by every state OpenDSS accepts."""
    grid = RestorationGrid("ieee13", coupling="networked")
    draw_scenario(grid, RANDOM, 2)
    net = read_network(grid)
    states = list(itertools.product((0, 1), repeat=len(grid.breaker_names)))
    radial = {frozenset(island_part(net, 0, s)) for s in states}
    feasible = [on for on in radial if grid.is_feasible(island_state(net, 0, set(on)))]
    failing = [on for on in radial if on not in feasible]
    assert feasible and failing
    kinds = set()
    for on in failing:
        cuts, kind = cuts_for(net, 0, set(on), grid.explain(island_state(net, 0, set(on))))
        kinds.add(kind)
        for terms, lower in cuts:
            assert sum(terms.get(s, 0.0) for s in on) < lower  # it cuts the failing state off
            for ok in feasible:
                assert sum(v for s, v in terms.items() if s in ok) >= lower - 1e-9, (sorted(on), kind, sorted(ok))
    assert "cover" in kinds


@pytest.fixture(scope="module")
def ieee123_cases():
    grid = RestorationGrid("ieee123", coupling="networked")
    return grid, read_network(grid)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(index=st.integers(0, 40), order=st.randoms(use_true_random=False), cut_at=st.integers(1, 26))
def test_a_cut_never_removes_a_state_opendss_accepts(ieee123_cases, index, order, cut_at):
    """IEEE123 networked: a random radial state one close beyond a feasible one (random close order);
    when it fails, every cut it earns keeps every feasible state met on the way (the walk's prefixes,
    subsets of it) and the feasible states that close other breakers instead of the last one."""
    grid, net = ieee123_cases
    draw_scenario(grid, RANDOM, index)
    island = net.islands[0]
    sections = [s for s in island.sections if island.breaker[s] not in grid.forbidden]
    on, feasible = set(), [set()]
    candidates = list(sections)
    order.shuffle(candidates)
    failed = None
    for s in candidates[:cut_at]:
        if island.parent[s] not in on and island.parent[s] not in island.core:
            continue
        state = island_state(net, 0, on | {s})
        if grid.is_feasible(state):
            on = on | {s}
            feasible.append(set(on))
        else:
            failed = on | {s}
            break
    if failed is None:
        return
    # feasible neighbours of the failing state: the feasible state plus another single section
    for s in sections:
        if s not in on and (island.parent[s] in on or island.parent[s] in island.core):
            if grid.is_feasible(island_state(net, 0, on | {s})):
                feasible.append(on | {s})
    cuts, kind = cuts_for(net, 0, failed, grid.explain(island_state(net, 0, failed)))
    assert cuts
    for terms, lower in cuts:
        assert sum(terms.get(s, 0.0) for s in failed) < lower
        for ok in feasible:
            assert sum(v for s, v in terms.items() if s in ok) >= lower - 1e-9, (index, kind, sorted(failed), sorted(ok))


@pytest.mark.parametrize("indices", [(0, 4), pytest.param((1, 2, 3, 5, 6, 7), marks=pytest.mark.slow)])
def test_scip_and_highs_give_the_same_optimum_on_ieee123_scenarios(shared_grid, indices):
    grid = shared_grid("ieee123")
    for index in indices:
        scenario = draw_scenario(grid, RANDOM, index)
        found = {}
        for solver in ("highs", "scip"):
            grid.set_scenario(scenario)
            found[solver] = solve_optimum(grid, use_cache=False, method="milp", milp={"solver": solver})
            assert found[solver]["status"] == "optimal" and found[solver]["milp_solver"] == solver
        a, b = found["highs"], found["scip"]
        # proven within 1e-4 each: the answers agree within the gap, and each bound holds the other's answer
        assert a["optimum_weighted"] == pytest.approx(b["optimum_weighted"], rel=1e-4)
        assert b["optimum_weighted"] <= a["upper_bound_weighted"] + 1e-6
        assert a["optimum_weighted"] <= b["upper_bound_weighted"] + 1e-6


def test_scip_with_no_time_reports_bounded_with_a_valid_bound(shared_grid):
    grid = shared_grid("ieee123")
    for limit in (1e-3, 0.3):
        found = solve_milp(grid, solver="scip", time_limit=limit)
        assert found["status"] == "bounded" and found["best"].feasible
        assert found["best"].restored_weighted <= found["upper_bound_weighted"] < math.inf


def test_scip_takes_the_warm_start_as_its_first_incumbent(shared_grid):
    """The greedy's state, completed by an LP, passes SCIP's own check (rows, cuts, the OpenDSS handler)
    and is its incumbent from the start: after a node limit of 1 its primal bound is at least the greedy's."""
    from marl_restore.optimum.milp.scip import IslandTree
    from marl_restore.optimum.milp.solve import AnswerSearch
    from marl_restore.policies import greedy_plan

    grid = shared_grid("ieee123")
    draw_scenario(grid, RANDOM, 3)
    greedy = greedy_plan(grid)
    net = read_network(grid)
    model = IslandModel(net, 0, net.scenario(), 1e-4)
    search = AnswerSearch(net, model, 0)
    search.seed(greedy["state"])
    assert search.value > 0
    tree = IslandTree(net, 0, model, search, 1e-4)
    assert tree.inject(search.best)
    tree.scip.setLongintParam("limits/nodes", 1)
    tree.solve(60.0)
    assert tree.scip.getNSols() >= 1 and tree.scip.getPrimalbound() >= search.weight(search.best) - 1e-6
    assert search.value >= greedy["restored_weighted"] - net.scenario().core_weighted - 1e-6


def test_solver_option_is_checked_and_keys_the_cache():
    grid = RestorationGrid("ieee13")
    with pytest.raises(ConfigError, match="optimum.milp.solver: 'gurobi'"):
        milp_options({"solver": "gurobi"})
    highs, scip = milp_options({"solver": "highs"}), milp_options({"solver": "scip"})
    assert highs["solver"] == "highs" and scip["solver"] == "scip" and highs["gap"] == scip["gap"]
    no_key = {k: v for k, v in highs.items() if k != "solver"}
    assert cache_key(grid, "milp", highs) == cache_key(grid, "milp", no_key)  # the HiGHS loop's keys as before
    assert cache_key(grid, "milp", scip) != cache_key(grid, "milp", highs)


def test_the_scip_model_has_the_highs_rows(shared_grid):
    """The tree is built from the HiGHS model as it stands: same columns, bounds, costs and rows."""
    from marl_restore.optimum.milp.scip import IslandTree
    from marl_restore.optimum.milp.solve import AnswerSearch

    grid = shared_grid("ieee123")
    net = read_network(grid)
    model = IslandModel(net, 0, net.scenario(), 1e-4)
    tree = IslandTree(net, 0, model, AnswerSearch(net, model, 0), 1e-4)
    lp = model.h.getLp()
    assert tree.scip.getNVars() == lp.num_col_ and tree.scip.getNConss() == lp.num_row_ + 1  # + the handler's
    costs = np.array([v.getObj() for v in tree.scip.getVars()])
    assert costs == pytest.approx(np.asarray(lp.col_cost_)) and costs.max() > 0
    binaries = [v for v in tree.scip.getVars() if v.vtype() in ("INTEGER", "BINARY")]
    assert len(binaries) == len(model.e)


@pytest.mark.slow
def test_scip_proves_the_highs_optimum_of_ieee8500_test_scenario_9(shared_grid):
    """A case where dual presolve reductions cut off the feasible optimum (bound 7254.17 against HiGHS's
    feasible 7278.71) until they were turned off (scip.py ``_params``)."""
    from marl_restore.policies import greedy_multi_plan

    grid = shared_grid("ieee8500")
    draw_scenario(grid, RANDOM, 9)
    start = greedy_multi_plan(grid)["state"]
    found = {solver: solve_milp(grid, solver=solver, time_limit=300, start=start) for solver in ("highs", "scip")}
    for solver, f in found.items():
        assert f["status"] == "optimal", solver
    a, b = found["highs"], found["scip"]
    assert a["best"].restored_weighted <= b["upper_bound_weighted"] + 1e-6
    assert b["best"].restored_weighted <= a["upper_bound_weighted"] + 1e-6
