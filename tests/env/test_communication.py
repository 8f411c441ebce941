"""env.communication: island messages stay inside an electrical island, ``none`` hears nothing, each island
switches once per step in training's selection and in execution; a few-episode run works under both."""

import json

import pytest
import torch

from marl_restore.agents import make_agents
from marl_restore.config import compose
from marl_restore.env import RestorationEnv
from marl_restore.env.observations import FORECAST_MARGIN, MESSAGES
from marl_restore.grid import RestorationGrid
from marl_restore.loops.collection import make_selector
from marl_restore.loops.demonstrations import demonstrations
from marl_restore.policies.island import execute_island
from marl_restore.policies.learned import LearnedPolicy


@pytest.fixture(scope="module")
def isolated():
    """IEEE123 with the ties open: five microgrids, five islands."""
    return RestorationGrid("ieee123", coupling="isolated")


def observations(env, state):
    result = env.grid.evaluate(state)
    return {g: env.observer(g, torch.tensor(state), result) for g in env.group_names}


def first_close(env, group, state):
    """A state with the group's first feasible close done."""
    for b in env.group_breakers[group]:
        nxt = tuple(1 if i == b else s for i, s in enumerate(state))
        if env.grid.is_feasible(nxt) and env.grid.evaluate(nxt).restored_kw > env.grid.evaluate(state).restored_kw:
            return nxt
    raise AssertionError(f"{group} has no close that adds load")


@pytest.mark.parametrize("communication", ["none", "island"])
def test_an_agent_hears_only_its_own_microgrid_and_island(isolated, communication):
    env = RestorationEnv(isolated, observation="local", communication=communication)
    state = isolated.post_outage_state
    assert len(env.observer.islands(state)) == 5
    extra = lambda g: len(env.group_breakers[g]) + MESSAGES if communication == "island" else 0
    for g in env.group_names:
        assert env.observer.size(g) == 4 * len(env.group_breakers[g]) + 3 * len(env.observer.group_ders[g]) + extra(g)
    before = observations(env, state)
    after = observations(env, first_close(env, "mg2", state))
    for g in env.group_names:  # mg2's close changes what mg2 hears and nothing any other microgrid hears
        assert torch.equal(before[g], after[g]) == (g != "mg2")
    if communication == "island":
        assert all(float(before[g][-1]) == pytest.approx(1 / 5) for g in env.group_names)  # alone in its island


def test_the_microgrids_of_one_island_hear_the_same_messages():
    env = RestorationEnv("ieee13", observation="local", communication="island")
    state = env.grid.post_outage_state
    assert env.observer.islands(state) == [list(env.group_names)]  # the ties join both microgrids
    heard = [o[-MESSAGES:] for o in observations(env, state).values()]
    assert torch.equal(heard[0][1:], heard[1][1:]) and float(heard[0][-1]) == 1.0
    g = env.grid  # one island headroom in kW, heard by each in its own DER kW rating
    own = [g.base_der_kw[env.observer.group_ders[k]].sum() for k in env.group_names]
    assert float(heard[0][0]) * own[0] == pytest.approx(float(heard[1][0]) * own[1], rel=1e-5) and float(heard[0][0]) > 0


def test_the_phase_forecast_matches_the_power_flow_after_a_close():
    """Each open breaker's forecast of the island reference's phase loading is what OpenDSS gives after
    its close (IEEE13, every single close from the post-outage state and from one a close further)."""
    env = RestorationEnv("ieee13", observation="local", communication="island")
    g, observer = env.grid, env.observer
    states = [g.post_outage_state, first_close(env, env.group_names[0], g.post_outage_state)]
    checked = 0
    for state in states:
        result = g.evaluate(state)
        for group in env.group_names:
            label = observer.island_of(group, state)
            forecast = observer.phase_forecast(group, state, result, label)
            reference = g._energized_islands(state)[2][label]
            n = len(env.group_breakers[group])
            assert torch.allclose(observations(env, state)[group][-MESSAGES - n:-MESSAGES],
                                  torch.tensor(forecast, dtype=torch.float32))
            for i, b in enumerate(env.group_breakers[group]):
                after = g.evaluate(tuple(1 if k == b else s for k, s in enumerate(state)))
                if not state[b] and after.converged and after.restored_kw > result.restored_kw + 1e-6:
                    assert forecast[i] == pytest.approx(after.der_phase_loading[reference], abs=0.02)
                    checked += 1
    assert checked >= 4


def test_the_phase_screen_masks_the_closes_forecast_over_the_limit_and_admits_the_teachers():
    """Training's mask under island drops each close whose phase forecast is over the reference's limit by
    more than the margin (IEEE13, along a greedy restoration), and a teacher's move (checked in OpenDSS)
    stays admitted by its step's mask."""
    cfg = compose(["+experiment=ieee13_scenarios", "train.demonstrations=20"])
    env = RestorationEnv("ieee13", cfg.env, seed=0)
    g, observer = env.grid, env.observer
    limit = 1 + g.spec.limits.der_tolerance + FORECAST_MARGIN
    state, screened = g.post_outage_state, 0
    for _ in range(6):
        result, masks = g.evaluate(state), env.action_masks(state)
        for group in env.group_names:
            forecast = observer.phase_forecast(group, state, result, observer.island_of(group, state))
            for i, b in enumerate(env.group_breakers[group]):
                if not state[b] and forecast[i] > limit:
                    assert not masks[group][2 * i]
                    screened += 1
        closes = [b for b in range(len(state)) if not state[b]
                  and g.is_feasible(tuple(1 if k == b else s for k, s in enumerate(state)))]
        if not closes:
            break
        state = tuple(1 if k == closes[0] else s for k, s in enumerate(state))
    assert screened > 0
    episodes = demonstrations(env, cfg)
    for group in env.group_names:
        assert episodes[group, "action_mask"].gather(-1, episodes[group, "action"].unsqueeze(-1)).all()


def test_island_selection_switches_once_per_island():
    cfg = compose(["env.observation=local", "env.communication=island", "env.mask_check=budget", "train.eps_max=0.3", "train.eps_min=0.3"])
    env = RestorationEnv("ieee13", cfg.env, seed=0)
    selector = make_selector(env, cfg, seed=1)
    td = env.reset()
    for _ in range(8):
        for g in env.group_names:  # random Q-values: the bids differ every step
            td[g, "action_value"] = torch.randn(env.n_actions[g])
        selector(td)
        state = env.breaker_state
        moving = [g for g in env.group_names if env.actions.changes(g, int(td[g, "action"]), state)]
        assert len(moving) <= 1 and env.is_joint_valid(td)  # one island here; the repair keeps it valid
        td = env.step(td)["next"]


def test_island_execution_switches_the_best_bid_and_never_violates():
    cfg = compose(["env.observation=local", "env.communication=island", "env.mask_check=budget"])
    env = RestorationEnv("ieee13", cfg.env, seed=0)
    torch.manual_seed(0)
    policy = LearnedPolicy(make_agents(env, cfg.agent))
    bids = {g: torch.rand(env.n_actions[g]) for g in env.group_names}  # fixed values: every close beats every open
    for q in bids.values():
        q[1::2] -= 2.0
    out = execute_island(env, lambda g, obs: bids[g])
    assert out["violations"] == 0 and out["steps"] == len(out["sequence"]) > 0
    best = max((float(q[0::2].max()), g) for g, q in bids.items())[1]
    assert out["sequence"][0]["actions"][best] != "stay"  # the highest bid switches first
    state = env.grid.post_outage_state
    for step in out["sequence"]:
        assert sum(a != "stay" for a in step["actions"].values()) == 1
        names = env.grid.breaker_names
        asked = tuple(s for s in state)
        for label in step["actions"].values():
            if label != "stay":
                verb, name = label.split(" ", 1)
                asked = tuple(int(verb == "close") if names[i] == name else s for i, s in enumerate(asked))
        assert env.grid.within_budget(asked)  # the island budget screens every bid
        if step["executed"]:
            state = asked
    assert env.grid.evaluate_fresh(tuple(out["state"])).feasible
    assert execute_island(env, policy.values)["violations"] == 0  # a learned policy's own values run too


def test_staying_never_outbids_a_close_in_execution_and_selection():
    """Values that rank a redundant open (staying) above every close: an island still closes until no
    member has an admissible close left, in execution and in training's greedy selection."""
    cfg = compose(["env.observation=local", "env.communication=island", "env.mask_check=budget", "env.opening=false",
                   "train.eps_max=0", "train.eps_min=0"])
    env = RestorationEnv("ieee13", cfg.env, seed=0)
    torch.manual_seed(0)
    bids = {g: torch.rand(env.n_actions[g]) for g in env.group_names}
    for q in bids.values():
        q[1::2] += 5.0  # every open (redundant while the breaker is open: staying) beats every close
    out = execute_island(env, lambda g, obs: bids[g])
    state = tuple(out["state"])
    assert out["violations"] == 0 and sum(state) > sum(env.grid.post_outage_state)
    fits = env.grid.flips_within_budget(state)
    for b, closed in enumerate(state):  # every close left is out of budget or refused by the power flow
        if not closed and fits[b] and b not in env.grid.forbidden:
            assert not env.grid.is_feasible(tuple(1 if i == b else s for i, s in enumerate(state)))
    selector, td = make_selector(env, cfg, seed=1), env.reset()
    for g in env.group_names:
        td[g, "action_value"] = bids[g]
    selector(td)
    moving = [g for g in env.group_names if env.actions.changes(g, int(td[g, "action"]), env.breaker_state)]
    assert len(moving) == 1 and int(td[moving[0], "action"]) % 2 == 0  # one close, though staying scores higher


def test_the_island_bids_advantages_over_staying():
    """``env.bids=advantage``: mg1's values are all higher than mg2's, but mg2's best close gains more over
    its staying: mg2 switches, in execution and in training's greedy selection (values would let mg1 switch)."""
    cfg = compose(["env.observation=local", "env.communication=island", "env.mask_check=budget", "env.opening=false",
                   "env.bids=advantage", "train.eps_max=0", "train.eps_min=0"])
    env = RestorationEnv("ieee13", cfg.env, seed=0)
    state = env.grid.post_outage_state
    mg1, mg2 = env.group_names
    bids = {mg1: torch.full((env.n_actions[mg1],), 10.0), mg2: torch.full((env.n_actions[mg2],), 1.0)}
    bids[mg1][0::2] += 0.1  # every mg1 close gains 0.1 over its staying
    close = next(i for i, b in enumerate(env.group_breakers[mg2]) if b not in env.grid.forbidden
                 and env.grid.is_feasible(tuple(1 if k == b else s for k, s in enumerate(state))))
    bids[mg2][2 * close] += 1.0
    out = execute_island(env, lambda g, obs: bids[g])
    assert out["sequence"][0]["actions"][mg2] == f"close {env.grid.breaker_names[env.group_breakers[mg2][close]]}"
    selector, td = make_selector(env, cfg, seed=1), env.reset()
    for g in env.group_names:
        td[g, "action_value"] = bids[g]
    selector(td)
    assert int(td[mg2, "action"]) == 2 * close and not env.actions.changes(mg1, int(td[mg1, "action"]), state)


@pytest.mark.parametrize("overrides, problem", [
    (["env.communication=island"], "env.observation=local"),
    (["env.communication=island", "env.observation=local", "env.mask_check=budget", "execution=turns"], "execution.turns"),
    (["env.communication=island", "env.observation=local"], "env.mask_check=budget"),
])
def test_island_settings_that_cannot_run_are_one_line(tmp_path, marl_cli, overrides, problem):
    done = marl_cli(tmp_path, *overrides)
    assert done.returncode != 0 and problem in done.stderr and done.stderr.count("error:") == 1


@pytest.mark.slow
@pytest.mark.parametrize("communication", ["none", "island"])
def test_a_few_episodes_train_and_evaluate_under_each_model(tmp_path, marl_cli, communication):
    trained = marl_cli(tmp_path, "+experiment=ieee13_scenarios", f"env.communication={communication}",
                       "train.episodes=6", "train.demonstrations=3", "train.eval_every=3",
                       "train.validation_scenarios=2", "train.solution_repeats=1")
    assert trained.returncode == 0, trained.stderr
    done = marl_cli(tmp_path, "task=evaluate", f"policy={tmp_path / 'run'}", "scenario=random",
                    "scenarios.count=3", run="evaluate")
    assert done.returncode == 0, done.stderr
    results = json.loads((tmp_path / "evaluate" / "results.json").read_text())
    assert results["communication"] == communication and results["violations"] == 0
    assert results["scenarios"] == 3
