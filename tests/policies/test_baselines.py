"""Baselines on the real OpenDSS cases: the look-ahead greedy, and the decentralized greedy on a shared clock
(with and without its island's broadcast)."""

import torch

from marl_restore.env import RestorationEnv
from marl_restore.policies import GreedyLocalClock, greedy_plan
from marl_restore.grid import RestorationGrid
from marl_restore.optimum import enumerate_optimum


def test_greedy_executes_only_checked_states_and_stays_below_the_optimum():
    grid = RestorationGrid("ieee13")
    plan = greedy_plan(grid)
    check = RestorationGrid("ieee13", cache_size=0)
    previous = grid.post_outage_state
    for state in map(tuple, plan["sequence"]):  # one close per step, each state fresh-checked
        assert sum(a != b for a, b in zip(state, previous)) == 1 and check.evaluate(state).feasible
        previous = state
    assert list(previous) == plan["state"]
    optimum = enumerate_optimum(grid)["best"].restored_weighted
    assert 0.95 * optimum < plan["restored_weighted"] <= optimum


def test_greedy_sees_load_behind_nested_breakers(shared_grid):
    """On IEEE123 some sections hang behind other breakers: the look-ahead closes the whole path."""
    grid = shared_grid("ieee123")
    plan = greedy_plan(grid)
    closed = [b for b, s in zip(grid.breaker_sections, plan["state"]) if s]
    cores = grid.energized_sections(grid.post_outage_state)
    assert any(u not in cores for u, _ in closed)  # a breaker whose upstream side was dead at the start
    assert grid.evaluate_fresh(plan["state"]).feasible


def test_forbidden_breakers_stay_open():
    grid = RestorationGrid("ieee13")
    free = greedy_plan(grid)
    first = next(b for b, s in enumerate(free["state"]) if s)
    plan = greedy_plan(grid, forbidden=frozenset({first}))
    assert plan["state"][first] == 0 and all(s[first] == 0 for s in plan["sequence"])
    assert grid.is_feasible(plan["state"]) and plan["restored_weighted"] > 0


def test_greedy_multi_keeps_its_best_ranking_and_checks_every_state(shared_grid):
    """IEEE123 test scenario 0 of scenario=random: per kW fills pv1's worst phase with ordinary load
    before the heavy priority lateral behind cb_l114; the priority-first ranking takes it first."""
    from marl_restore.config import compose
    from marl_restore.env import sampler
    from marl_restore.grid.scenario import draw_scenario
    from marl_restore.policies import greedy_multi_plan
    from marl_restore.policies.greedy import RANKINGS

    cfg = compose(["feeder=ieee123", "scenario=random"])
    grid = shared_grid("ieee123")
    grid.set_scenario(draw_scenario(grid, sampler(cfg, "test", 0), 0))
    runs = {r: greedy_plan(grid, ranking=r)["restored_weighted"] for r in RANKINGS}
    plan = greedy_multi_plan(grid)
    assert plan["restored_weighted"] == max(runs.values()) > 1.2 * runs["per_kw"]
    assert plan["ranking"] != "per_kw" and plan["policy"] == "greedy_multi"
    previous = grid.post_outage_state
    for state in map(tuple, plan["sequence"]):  # one close per step, each state fresh-checked
        assert sum(a != b for a, b in zip(state, previous)) == 1 and grid.evaluate_fresh(state).feasible
        previous = state
    assert list(previous) == plan["state"]


def test_the_clock_asks_a_refused_close_again_only_after_its_backoff():
    """GreedyLocalClock: its stages order moves by weight per kW, then weighted gain; a close refused
    at stage s is held until stage s + backoff (execution's own ban is lifted), then asked again; a
    second refusal holds it backoff**2 stages."""
    env = RestorationEnv("ieee13", observation="local")
    grid, clock = env.grid, GreedyLocalClock(env, backoff=4)
    levels = [level for level, _, _ in clock.schedule]
    assert levels == sorted(levels, reverse=True) and clock.schedule[-1][2] == 0.0
    group, state = env.group_names[0], grid.post_outage_state
    observation = env.observer(group, torch.tensor(state), grid.evaluate(state))
    clock.schedule = [(0.0, float("inf"), 0.0)] * 40  # every stage accepts every move
    first = clock(group, observation, set())
    assert env.actions.changes(group, first, state)
    clock.stage = 10
    clock.refused(group, first)
    for stage, held in ((11, True), (13, True), (14, False)):
        clock.stage = stage
        assert (clock(group, observation, {first}) != first) == held, stage
    clock.refused(group, first)  # the second refusal, at stage 14: held 16 stages
    clock.stage = 29
    assert clock(group, observation, set()) != first
    clock.stage = 30
    assert clock(group, observation, set()) == first


def test_the_island_broadcast_gives_the_islands_budget_and_its_reference_units_phases():
    """greedy_island_clock's screens: IEEE13 after cb634, all three PVs in one island. mg2 reads the
    island's available kW (its own measurements vouch for less), and its phase screen holds back
    cb675, which would overload a phase of mg1's reference unit: its own screen sees no reference of
    its own, and the power flow refuses that close on a DER's phase."""
    from marl_restore.policies import GreedyLocal
    from marl_restore.policies.budget import LocalBudget
    from marl_restore.policies.phase import PhaseScreen

    env = RestorationEnv("ieee13", observation="local")
    grid, names = env.grid, env.grid.breaker_names
    state = tuple(int(n == "cb634") for n in names)
    result = grid.evaluate(state)
    assert result.feasible
    island = grid.island_ders(state, 0)
    assert sorted(island) == [0, 1, 2]
    local, shared = LocalBudget(env, GreedyLocal(env)), LocalBudget(env, GreedyLocal(env), island=True)
    observation = env.observer("mg2", torch.tensor(state), result)
    rating = float(grid.base_der_kw[env.observer.group_ders["mg2"]].sum())
    assert abs(shared.island_available("mg2", observation)[0] * rating - grid.der_kw_cap[island].sum()) < 1e-6
    assert shared.island_available("mg2", observation)[0] > local.island_available("mg2", observation)[0]
    cb675 = 2 * env.group_breakers["mg2"].index(names.index("cb675"))
    assert PhaseScreen(env, GreedyLocal(env)).overloads("mg2", observation) == set()
    assert PhaseScreen(env, GreedyLocal(env), island=True).overloads("mg2", observation) == {cb675}
    closed = tuple(1 if n == "cb675" else s for n, s in zip(names, state))
    refused = grid.evaluate(closed)
    assert not refused.feasible and refused.violations == ("der_phase:pv1",)  # mg1's unit


def test_the_clock_takes_the_larger_of_two_critical_sections_first():
    """IEEE13 test scenario 17: cb634 (378 kW) and cb671 (1327 kW) are both critical and do not fit
    together. The clock's gain thresholds start at the case's largest possible gain, so its first
    stage takes cb671, as greedy_multi does (a fixed top of 2000 kW took cb634 first: 63 % below)."""
    from marl_restore.config import compose
    from marl_restore.env import sampler
    from marl_restore.grid.scenario import draw_scenario
    from marl_restore.tasks.evaluate import make_policy
    from marl_restore.policies import greedy_multi_plan

    cfg = compose(["feeder=ieee13", "scenario=random", "policy=greedy_local_clock"])
    grid = RestorationGrid.from_config(cfg)
    _, run, _, _, _ = make_policy(cfg, grid)
    grid.set_scenario(draw_scenario(grid, sampler(cfg, "test", 0), 17))
    result = run()
    first = next(s for s in result["sequence"] if s["executed"])
    assert list(first["actions"].values()).count("close cb671") == 1
    assert result["restored_weighted"] >= 0.99 * greedy_multi_plan(grid)["restored_weighted"]
