"""The local budget screen (and its priority variant, execution.fill=greedy_local_priority) and the own-phase screen
(execution.phase_screen=true) on real IEEE123 power flows."""

import random

import numpy as np
import torch

from marl_restore.env import RestorationEnv
from marl_restore.grid.scenario import Scenario, ScenarioSampler, draw_scenario
from marl_restore.policies import GreedyLocal, execute
from marl_restore.policies.budget import LocalBudget
from marl_restore.policies.phase import PhaseScreen

SCENARIOS = ScenarioSampler(der_available=(0.5, 1.0), load_scale=(0.8, 1.2), priority_probability=0.2,
                            priority_weight=(2.0, 5.0), stuck_open=0.1, faulted=0.05, seed=5)


def island_kw(grid, state, result, ders):
    """(available, spare) kW of the island holding ``ders``, from the power flow."""
    island = next(s for s in grid.islands(state) if grid.der_section[ders[0]] in s)
    members = [i for i, s in enumerate(grid.der_section) if s in island]
    available = float(grid.der_kw_cap[members].sum())
    return available, available - float(sum(result.der_kw[i] for i in members))


def stay(env):
    return lambda g, obs, banned: env.actions.idle(g, bool(obs[0] == 1))


def feasible_walk(grid, rng, steps):
    """Feasible breaker states from the post-outage one, each closing one random breaker that fits."""
    state = list(grid.post_outage_state)
    for _ in range(steps):
        yield state
        closes = [b for b, s in enumerate(state) if not s and b not in grid.forbidden]
        rng.shuffle(closes)
        nxt = next((b for b in closes if grid.is_feasible(state[:b] + [1] + state[b + 1:])), None)
        if nxt is None:
            return
        state = state[:nxt] + [1] + state[nxt + 1:]


def test_spare_never_exceeds_the_island_spare():
    """On random feasible states of random scenarios, what each agent vouches for is at most what its
    island has spare, and so is every estimate it learned in a fill."""
    env = RestorationEnv("ieee123", observation="local", mask_check="budget")
    grid, budget, rng = env.grid, LocalBudget(env, GreedyLocal(env)), random.Random(0)
    checked = learned = 0
    for index in range(4):
        grid.set_scenario(draw_scenario(grid, SCENARIOS, index))
        env.observer.refresh()
        budget.reset()  # the last fill's estimates belong to the last scenario
        for state in feasible_walk(grid, rng, 12):
            result = grid.evaluate(tuple(state))
            for g in env.group_names:
                ders, rating = env.observer.group_ders[g], float(grid.base_der_kw[env.observer.group_ders[g]].sum())
                _, spare = island_kw(grid, tuple(state), result, ders)
                assert budget.spare(g, env.observer(g, torch.tensor(state), result)) * rating <= spare + 1e-6
                checked += 1
        final = grid.evaluate(tuple(execute(env, stay(env), fill=budget)["state"]))  # the estimates a fill learns
        learned += len(budget.estimate)
        for g, estimate in budget.estimate.items():
            ders = env.observer.group_ders[g]
            available, _ = island_kw(grid, final.state, final, ders)
            assert estimate * float(grid.base_der_kw[ders].sum()) <= available * 1.02
    grid.set_scenario(draw_scenario(grid, SCENARIOS, 0))
    assert checked > 100 and learned > 0


def test_budget_fill_asks_less_in_vain_and_stays_safe():
    env = RestorationEnv("ieee123", observation="local", mask_check="budget")
    plain, screened = GreedyLocal(env), LocalBudget(env, GreedyLocal(env))
    refused = {"plain": 0, "screened": 0}
    for index in range(5):
        env.grid.set_scenario(draw_scenario(env.grid, SCENARIOS, index))
        env.observer.refresh()
        for name, fill in (("plain", plain), ("screened", screened)):
            result = execute(env, stay(env), fill=fill)
            assert result["violations"] == 0 and env.grid.evaluate_fresh(tuple(result["state"])).feasible
            refused[name] += result["rejected"]
            if name == "screened":
                assert result["restored_weighted"] > 0
    assert refused["screened"] < refused["plain"]


def test_priority_screen_holds_back_ordinary_load_only():
    """On random feasible states, the priority screen holds back what the plain one does except closes
    whose energized load weighs more than an ordinary load; some such closes are held back by the
    plain screen and asked for by this one, and none of ordinary load."""
    env = RestorationEnv("ieee123", observation="local", mask_check="budget")
    grid, rng = env.grid, random.Random(1)
    held = {}
    record = lambda name: lambda g, obs, banned: held.__setitem__(name, set(banned)) or env.actions.idle(g, bool(obs[0] == 1))  # noqa: E731
    plain, priority = LocalBudget(env, record("plain")), LocalBudget(env, record("priority"), priority=True)
    released = ordinary = 0
    for index in range(6):
        grid.set_scenario(draw_scenario(grid, SCENARIOS, index))
        env.observer.refresh()
        for state in feasible_walk(grid, rng, 10):
            result = grid.evaluate(tuple(state))
            for g in env.group_names:
                obs = env.observer(g, torch.tensor(state), result)
                plain(g, obs, set())
                priority(g, obs, set())
                assert held["priority"] <= held["plain"]
                for action in held["plain"] - held["priority"]:
                    b = env.group_breakers[g][action // 2]
                    new = grid.energized_sections(state[:b] + [1] + state[b + 1:]) - grid.energized_sections(state)
                    weights = grid.load_weight[np.isin(grid.load_section, list(new))]
                    released += 1
                    ordinary += bool(weights.size == 0 or weights.max() <= 1.0)
    grid.set_scenario(draw_scenario(grid, SCENARIOS, 0))
    assert released > 0 and ordinary == 0


def test_screen_holds_back_only_closes_that_overload_the_agents_own_phase():
    """On random feasible states of random scenarios nearly every close the screen holds back without
    a share is refused by OpenDSS on a phase current of the agent's own DER (the prediction errs on the
    optimistic side), and it holds some back; the reference's share from an island bound holds back more."""
    env = RestorationEnv("ieee123", observation="local", mask_check="budget")
    grid, rng = env.grid, random.Random(0)
    screens = {"no share": PhaseScreen(env, GreedyLocal(env)),  # the reference's share of the balanced part: 0
               "budget share": PhaseScreen(env, LocalBudget(env, GreedyLocal(env)))}  # from the island bound
    held, wrong = dict.fromkeys(screens, 0), dict.fromkeys(screens, 0)
    for index in range(8):
        draw_scenario(grid, SCENARIOS, index)
        env.observer.refresh()
        for screen in screens.values():
            screen.reset()
        for state in feasible_walk(grid, rng, 14):
            result = grid.evaluate(tuple(state))
            for g in env.group_names:
                own = {f"der_phase:{grid.der_names[d]}" for d in env.observer.group_ders[g]}
                obs = env.observer(g, torch.tensor(state), result)
                for name, screen in screens.items():
                    for action in screen.overloads(g, obs):
                        b = env.group_breakers[g][action // 2]
                        after = grid.evaluate(tuple(state[:b] + [1] + state[b + 1:]))
                        held[name] += 1
                        wrong[name] += not (own & set(after.violations))
    grid.set_scenario(Scenario())
    assert held["no share"] >= 10 and wrong["no share"] <= 0.05 * held["no share"]
    assert held["budget share"] > held["no share"]  # it trades some closes that fit for fewer refusals


def test_screened_fill_asks_less_in_vain_and_stays_safe():
    env = RestorationEnv("ieee123", observation="local", mask_check="budget")
    plain = GreedyLocal(env)
    screened = PhaseScreen(env, GreedyLocal(env))
    refused = {"plain": 0, "screened": 0}
    for index in range(6):
        draw_scenario(env.grid, SCENARIOS, index)
        for name, fill in (("plain", plain), ("screened", screened)):
            result = execute(env, stay(env), fill=fill)
            assert result["violations"] == 0 and env.grid.evaluate_fresh(tuple(result["state"])).feasible
            refused[name] += result["rejected"]
    env.grid.set_scenario(Scenario())
    assert refused["screened"] < refused["plain"]


def test_building_a_phase_screen_keeps_the_grids_active_scenario(shared_grid):
    """The screen reads the sections' fixed per-phase layout from the grid (solved once in the spec's own
    case); the scenario the env is running stays active, its demand as it was."""
    env = RestorationEnv(shared_grid("ieee13"), observation="local")
    grid = env.grid
    scenario = draw_scenario(grid, SCENARIOS, 3)
    demand = grid.load_rated_kw.copy()
    screen = PhaseScreen(env, GreedyLocal(env))
    assert grid.scenario is scenario and np.array_equal(grid.load_rated_kw, demand)
    assert PhaseScreen(env, GreedyLocal(env)).flows is screen.flows  # the layout is solved once per grid
    grid.set_scenario(Scenario())
