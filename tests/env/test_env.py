"""RestorationEnv on the real IEEE13 OpenDSS model and real TorchRL machinery."""

from __future__ import annotations

import functools
import pickle

import numpy as np
import pytest
import torch
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from marl_restore.config import compose
from marl_restore.env import RestorationEnv, env_factory, make_env
from marl_restore.errors import ConfigError
from marl_restore.grid import RestorationGrid, SpecError, parse_spec
from marl_restore.grid.spec import spec_path

# IEEE13 breaker order: mg1 = cb646 cb645 cb634 cb670, mg2 = cb611 cb652 cb671 cb692 cb675.
CLOSE = [0, 2, 4, 6, 8]  # "close the k-th breaker of the group"


@pytest.fixture(scope="module")
def reference() -> RestorationGrid:
    """A second engine: every reported figure is checked against an independent fresh solve."""
    return RestorationGrid("ieee13")


@pytest.fixture(scope="module")
def envs() -> dict:
    return {sa: RestorationEnv("ieee13", single_agent=sa, horizon=10, seed=0) for sa in (False, True)}


def play(env: RestorationEnv, joint_actions: list[dict]) -> list[dict]:
    """Step a single env through the given joint actions, recording what it reports."""
    td = env.reset()
    out = []
    for actions in joint_actions:
        for group, a in actions.items():
            td[group, "action"] = torch.tensor(a)
        td = env.step(td)
        nxt = td["next"]
        out.append({"state": nxt["breaker_state"].tolist(), "reward": nxt["reward"].item(),
                    "violation": nxt["violation"].item(), "count": nxt["violation_count"].item()})
        td = step_mdp(td)
    return out


@pytest.mark.parametrize("single_agent", [False, True])
@pytest.mark.parametrize("masked", [True, False])
def test_check_env_specs(single_agent, masked):
    env = RestorationEnv("ieee13", single_agent=single_agent, masked=masked, seed=0)
    check_env_specs(env)


def test_groups_keys_and_sizes(envs):
    multi, central = envs[False], envs[True]
    assert multi.group_names == ["mg1", "mg2"]
    assert multi.n_actions == {"mg1": 8, "mg2": 10}
    assert central.group_names == ["central"] and central.n_actions == {"central": 18}
    td = multi.reset()
    assert td["mg1", "observation"].dtype == torch.float32 and td["mg1", "observation"].shape == (4,)
    assert td["mg2", "action_mask"].dtype == torch.bool and td["mg2", "action_mask"].shape == (10,)
    assert td["breaker_state"].tolist() == [0] * 9
    assert td["violation_count"].item() == 0 and not td["done"].item()
    assert multi.full_action_spec["mg2", "action"].n == 10


def test_masks_are_single_action_feasibility(envs, reference):
    env = envs[False]
    # A feasible state where closing cb634 (mg1 action 4) alone overloads pv1's phase current.
    state = (0, 0, 0, 0, 0, 1, 1, 1, 0)
    masks = env.action_masks(state)
    assert not masks["mg1"][4] and masks["mg1"][env.actions.stay("mg1", state)]  # staying is valid
    for group, breakers in env.group_breakers.items():
        for local, k in enumerate(breakers):
            for a, closed in ((2 * local, 1), (2 * local + 1, 0)):
                nxt = list(state)
                nxt[k] = closed
                assert masks[group][a].item() == reference.evaluate_fresh(nxt).feasible, (group, a)
    assert not envs[False].action_masks(state)["mg1"][4]
    unmasked = RestorationEnv(env.grid, masked=False)
    assert all(m.all() for m in unmasked.action_masks(state).values())


def test_budget_masks_are_the_screen_alone(envs, reference):
    exact = envs[False]
    budget = RestorationEnv(exact.grid, mask_check="budget")
    rng = np.random.default_rng(1)
    for _ in range(30):
        state = tuple(int(x) for x in rng.integers(0, 2, 9))
        fast, full = budget.action_masks(state), exact.action_masks(state)
        for group, breakers in budget.group_breakers.items():
            assert bool((full[group] <= fast[group]).all())  # never masks out a valid action
            for local, k in enumerate(breakers):
                for a, closed in ((2 * local, 1), (2 * local + 1, 0)):
                    nxt = list(state)
                    nxt[k] = closed
                    no_op = state[k] == closed
                    assert fast[group][a].item() == (no_op or not reference.over_budget(nxt))
    with pytest.raises(ConfigError, match="env.mask_check: 'lazy'"):
        RestorationEnv(exact.grid, mask_check="lazy")


@settings(max_examples=60, deadline=None)
@given(data=st.data(), single_agent=st.booleans())
def test_masked_random_play_never_leaves_the_feasible_set(envs, reference, data, single_agent):
    env = envs[single_agent]
    td = env.reset()
    for _ in range(env.horizon):
        state = tuple(td["breaker_state"].tolist())
        for group in env.group_names:
            valid = td[group, "action_mask"].nonzero().flatten().tolist()
            td[group, "action"] = torch.tensor(data.draw(st.sampled_from(valid)))
        proposed = env.joint_next_state(td)
        td = env.step(td)
        nxt = td["next"]
        now = tuple(nxt["breaker_state"].tolist())
        fresh = reference.evaluate_fresh(now)
        assert fresh.feasible, fresh.violations
        assert nxt["restored_kw"].item() == pytest.approx(fresh.restored_kw, rel=1e-5, abs=1e-3)
        assert nxt["restored_weighted"].item() == pytest.approx(fresh.restored_weighted, rel=1e-6)
        for group, breakers in env.group_breakers.items():
            assert nxt[group, "observation"].tolist() == [float(now[k]) for k in breakers]
        # Single actions are masked exactly; a joint of individually valid actions may still be invalid.
        joint_ok = reference.evaluate_fresh(proposed).feasible
        assert nxt["violation"].item() == (not joint_ok)
        if single_agent:
            assert joint_ok
        if joint_ok:
            assert now == proposed
            assert nxt["reward"].item() == pytest.approx(fresh.restored_weighted / env.grid.total_weighted, rel=1e-6)
        else:
            assert now == state and nxt["reward"].item() == env.penalty
        td = step_mdp(td)
    assert td["done"].item() and td["truncated"].item() and not td["terminated"].item()


def test_unmasked_violations_are_penalized_counted_and_rolled_back():
    env = RestorationEnv("ieee13", masked=False, single_agent=True, penalty=-2.5, horizon=20)
    # Closing cb646..cb652 in order stays feasible (1298 kW); cb671 then overloads pv1's phase current.
    steps = [{"central": a} for a in (0, 2, 4, 6, 8, 10)] + [{"central": 12}] * 2 + [{"central": 1}]
    out = play(env, steps)
    assert [o["violation"] for o in out] == [False] * 6 + [True, True, False]
    assert [o["count"] for o in out] == [0] * 6 + [1, 2, 2]
    closed6 = [1] * 6 + [0, 0, 0]
    assert out[5]["state"] == out[6]["state"] == out[7]["state"] == closed6
    assert out[6]["reward"] == out[7]["reward"] == -2.5
    assert out[8]["state"] == [0] + [1] * 5 + [0, 0, 0] and out[8]["reward"] > 0
    assert env.reset()["violation_count"].item() == 0


def test_masked_env_rolls_back_a_jointly_invalid_action(envs):
    env = envs[False]
    # From the post-outage state mg1 may close cb634 and mg2 cb675, but not both: pv1's phase current.
    td = env.reset()
    before = td["breaker_state"].tolist()
    masks = {g: td[g, "action_mask"] for g in env.group_names}
    assert masks["mg1"][CLOSE[2]] and masks["mg2"][CLOSE[4]]  # each valid alone ...
    joint = {"mg1": CLOSE[2], "mg2": CLOSE[4]}
    assert not env.is_joint_valid(joint)  # ... but not together
    assert env.is_joint_valid({"mg1": CLOSE[2], "mg2": 1})
    td.update({g: {"action": torch.tensor(a)} for g, a in joint.items()})
    nxt = env.step(td)["next"]
    assert nxt["violation"].item() and nxt["violation_count"].item() == 1
    assert nxt["breaker_state"].tolist() == before


def test_joint_oracle_inputs(envs):
    env = envs[False]
    env.reset()
    state = [1, 0, 0, 0, 0, 0, 1, 0, 0]
    assert env.joint_next_state({"mg1": 1, "mg2": 0}, state) == (0, 0, 0, 0, 1, 0, 1, 0, 0)
    stays = [env.actions.stay(g, state) for g in env.group_names]
    assert env.joint_next_state(stays, torch.tensor(state)) == tuple(state)  # both stay
    assert env.joint_next_state((torch.tensor(2), 8)) == (0, 1, 0, 0, 0, 0, 0, 0, 1)  # current state
    assert env.breaker_state == (0,) * 9  # the oracle never moves the env
    with pytest.raises(ValueError, match="outside"):
        env.joint_next_state({"mg1": 9, "mg2": 0})
    with pytest.raises(ValueError, match="lacks"):
        env.joint_next_state({"mg1": 0})
    assert envs[True].joint_next_state([17], (0,) * 9) == (0,) * 9  # open the open cb675: unchanged


def test_rand_action_respects_masks_and_seed(envs):
    env = envs[False]
    td = env.reset()
    td["mg1", "action_mask"] = torch.tensor([False, False, True, False, False, False, False, True])
    picks = {env.rand_action(td.clone())["mg1", "action"].item() for _ in range(200)}
    assert picks == {2, 7}
    env.set_seed(7)
    a = env.rollout(10)
    env.set_seed(7)
    b = env.rollout(10)
    twin = RestorationEnv("ieee13", seed=7)
    c = twin.rollout(10)
    assert (a == b).all() and (a == c).all()
    env.set_seed(8)
    d = env.rollout(10)
    assert not (a["mg1", "action"] == d["mg1", "action"]).all() or not (a["mg2", "action"] == d["mg2", "action"]).all()


def test_horizon_truncates():
    env = RestorationEnv("ieee13", horizon=4, seed=0)
    r = env.rollout(50)
    assert r.shape == (4,)
    assert r["next", "truncated"].squeeze(-1).tolist() == [False, False, False, True]
    assert not r["next", "terminated"].any()


SCRIPTS = [  # per step: (mg1, mg2) actions of copy 0 and copy 1
    [(0, 0), (2, 2), (4, 4), (6, 6)],  # the last joint action is invalid: rolled back in the worker
    [(1, 8), (0, 4), (3, 9), (2, 2)],
]


@pytest.mark.parametrize("batched", [SerialEnv, pytest.param(ParallelEnv, marks=pytest.mark.slow)])  # spawned workers
def test_batched_envs_match_a_single_env(batched):
    factory = functools.partial(RestorationEnv, "ieee13", horizon=4)
    single = factory()
    expected = [play(single, [{"mg1": s[0], "mg2": s[1]} for s in script]) for script in SCRIPTS]
    env = batched(2, factory)
    try:
        td = env.reset()
        for t in range(4):
            for g, col in (("mg1", 0), ("mg2", 1)):
                td[g, "action"] = torch.tensor([SCRIPTS[0][t][col], SCRIPTS[1][t][col]])
            td = env.step(td)
            for i in range(2):
                nxt = td["next"][i]
                assert nxt["breaker_state"].tolist() == expected[i][t]["state"]
                assert nxt["reward"].item() == pytest.approx(expected[i][t]["reward"])
                assert nxt["violation_count"].item() == expected[i][t]["count"]
            td = step_mdp(td)
        assert td["done"].all() and expected[0][-1]["count"] == 1
    finally:
        env.close()


def test_hydra_config_builds_picklable_factory():
    cfg = compose(["env.single_agent=true", "env.horizon=3", "env.penalty=-5"])
    factory = pickle.loads(pickle.dumps(env_factory(cfg)))
    env = factory()
    assert env.group_names == ["central"] and env.horizon == 3 and env.penalty == -5.0
    assert make_env(cfg).rollout(10).shape == (3,)
    for override, key in (("+env.bogus=1", "env.bogus"), ("env.horizon=0", "env.horizon"),
                          ("env.masked=maybe", "env.masked"), ("env.penalty=5", "env.penalty")):
        with pytest.raises(ConfigError, match=key):
            compose([override])


def test_reserved_group_name_is_a_spec_error():
    data = yaml.safe_load(spec_path("ieee13").read_text())
    data["microgrids"][0]["name"] = "reward"
    with pytest.raises(SpecError, match="reserved"):
        RestorationEnv(parse_spec(data, source="renamed.yaml"))


def test_gain_reward_sums_to_the_final_share():
    env = RestorationEnv("ieee13", reward="gain", seed=0)
    td = env.rollout(10, break_when_any_done=True)
    final = td["next", "restored_weighted"][-1].item()
    start = env.grid.evaluate(env.grid.post_outage_state).restored_weighted
    rewards = td["next", "reward"][~td["next", "violation"].reshape(-1)]
    assert rewards.sum().item() == pytest.approx((final - start) / env.grid.total_weighted, abs=1e-5)


def test_local_observation_holds_what_each_agent_measures_in_its_own_microgrid():
    env = RestorationEnv("ieee13", observation="local")
    td = env.reset()
    before = td["mg2", "observation"][-1].item()
    action = env.full_action_spec.zero()
    action["mg2", "action"] = torch.tensor(4)  # close cb671 (mg2's grid-forming DERs pick up its load)
    td = env.step(td.update(action))["next"]
    result = env.grid.evaluate(tuple(td["breaker_state"].tolist()))
    for group in env.group_names:
        n, ders = len(env.group_breakers[group]), env.observer.group_ders[group]
        obs = td[group, "observation"]
        assert obs.shape == (4 * n + 3 * len(ders),)
        assert obs[:n].tolist() == td["breaker_state"][env.group_breakers[group]].float().tolist()
        output = np.asarray(result.der_kw)[ders] / env.grid.der_kw_cap[ders]
        assert obs[4 * n + len(ders):4 * n + 2 * len(ders)].numpy() == pytest.approx(output, abs=1e-5)
        assert obs[4 * n + 2 * len(ders):].numpy() == pytest.approx(np.asarray(result.der_phase_loading)[ders], abs=1e-5)
    assert td["mg2", "observation"][-1] > before  # its phase current rose with the load it picked up


@pytest.mark.parametrize("masked", [True, False])
def test_without_opening_a_closed_breaker_cannot_be_opened(masked):
    env = RestorationEnv("ieee13", masked=masked, opening=False)
    td = env.reset()
    assert td["mg2", "action_mask"][1::2].all()  # opening an open breaker changes nothing: still allowed
    action = env.full_action_spec.zero()
    action["mg2", "action"] = torch.tensor(4)  # close cb671
    td = env.step(td.update(action))["next"]
    mask = td["mg2", "action_mask"]
    assert not mask[5] and mask[1] and mask[3]  # open cb671 is gone, the other opens stay
    assert RestorationEnv("ieee13", masked=masked).action_masks(td["breaker_state"])["mg2"][5]  # the default keeps it


def test_execution_never_opens_when_opening_is_off():
    from marl_restore.policies import execute

    def toggle(group, obs, banned):  # mg1 closes cb646, then wants it open again; mg2 re-opens an open breaker
        if group == "mg2":
            return 1
        return 1 if obs[0] == 1 and 1 not in banned else 0

    default = execute(RestorationEnv("ieee13"), toggle)
    assert any(s["actions"]["mg1"] == "open cb646" and s["executed"] for s in default["sequence"][1:])
    kept = execute(RestorationEnv("ieee13", opening=False), toggle)
    assert "cb646" in kept["closed_breakers"] and kept["steps"] == 1
    # mg2 re-opening an open breaker changes nothing: the record says so instead of "open ..."
    assert {s["actions"]["mg2"] for s in default["sequence"]} == {"stay"}


def test_refused_agents_back_off_by_waiting_and_keep_their_best_close(joint_conflict):
    from marl_restore.policies import execute

    env = RestorationEnv("ieee13", horizon=10, mask_check="budget")
    g1, g2 = env.group_names
    first = joint_conflict(env)
    labels = {g: env.actions.label(g, a, env.grid.breaker_names) for g, a in first.items()}

    def prefer(group, obs, banned):  # each agent's best is its half of a pair that fits alone, not together
        return first[group] if first[group] not in banned else env.actions.idle(group, bool(obs[0] == 1))

    runs = [execute(env, prefer, seed=seed) for seed in (0, 0, 1, 2, 3)]
    assert runs[0]["sequence"] == runs[1]["sequence"]  # the coins are seeded
    separated = 0
    for run in runs:
        steps = run["sequence"]
        assert run["violations"] == 0 and not steps[0]["executed"] and run["steps"] <= env.horizon
        # an agent waited while the other's best close went through alone
        separated += any(s["executed"] and sum(s["actions"][g] == labels[g] for g in (g1, g2)) == 1 for s in steps)
    assert separated >= 3
