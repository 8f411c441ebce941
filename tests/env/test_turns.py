"""Training taking turns (env.turns): one agent acts per step in group order, the others may only stay;
each agent learns from its own turns; the teacher and the execution take turns the same way."""

from __future__ import annotations

import pytest
import torch

from marl_restore.agents import make_agents
from marl_restore.config import AgentConfig, compose, group_defaults
from marl_restore.env import RestorationEnv, make_env
from marl_restore.loops.demonstrations import demonstrations
from marl_restore.policies import execute


@pytest.fixture(scope="module")
def env(shared_grid):
    return RestorationEnv(shared_grid("ieee13"), turns=True, horizon=8, observation="local", opening=False, seed=0)


def test_only_the_acting_agent_may_move(env):
    batch = env.rollout(env.horizon, break_when_any_done=False)  # random play within the masks
    turns = batch["turn"].flatten().tolist()
    assert turns == [t % len(env.group_names) for t in range(env.horizon)]
    states = torch.cat([batch["breaker_state"][:1], batch["next", "breaker_state"]]).tolist()
    for t, acting in enumerate(turns):
        for i, g in enumerate(env.group_names):
            mask = batch[g, "action_mask"][t]
            if i != acting:
                assert mask.sum() == 1 and not env.actions.changes(g, int(mask.nonzero()), states[t])
        moved = [b for b, (x, y) in enumerate(zip(states[t], states[t + 1])) if x != y]
        assert set(moved) <= set(env.group_breakers[env.group_names[acting]])
    # an action sent for an agent whose turn it is not is ignored
    td = env.reset()
    other = env.group_names[1]
    close = next(2 * i for i in range(len(env.group_breakers[other])) if env.actions.changes(other, 2 * i, env.breaker_state))
    td[other, "action"] = torch.tensor(close)
    td[env.group_names[0], "action"] = torch.tensor(env.actions.stay(env.group_names[0], env.breaker_state))
    assert env.step(td)["next", "breaker_state"].tolist() == list(env.grid.post_outage_state)


def test_each_agent_learns_from_its_own_turns(env):
    batch = env.rollout(env.horizon, break_when_any_done=False)
    agents = make_agents(env, group_defaults(AgentConfig, "agent/dqn.yaml"))
    n, reward = len(agents), batch["next", "reward"].flatten()
    for agent in agents:
        steps = agent.own_steps(batch)
        rows = list(range(agent.turn_index, env.horizon, n))
        assert len(steps) == len(rows)
        for k, t in enumerate(rows):
            end = min(t + n, env.horizon) - 1
            assert torch.equal(steps[agent.name, "observation"][k], batch[agent.name, "observation"][t])
            # the next observation is the agent's own at its next turn: its real mask, not a forced stay
            assert torch.equal(steps["next", agent.name, "observation"][k], batch["next", agent.name, "observation"][end])
            if end + 1 < env.horizon:
                assert torch.equal(steps["next", agent.name, "action_mask"][k], batch[agent.name, "action_mask"][end + 1])
            assert float(steps["next", "reward"][k]) == pytest.approx(float(reward[t:end + 1].sum()))
            assert bool(steps["next", "done"][k]) == (end == env.horizon - 1)
        agent.extend(batch)
        assert len(agent.buffer) == len(rows)
        assert torch.isfinite(torch.tensor(agent.update()))


def test_teacher_and_execution_take_turns(shared_grid):
    cfg = compose(["+experiment=ieee13_scenarios", "env.turns=true", "env.horizon=12", "train.demonstrations=4"])
    env = make_env(cfg, shared_grid("ieee13"))
    episodes = demonstrations(env, cfg)
    assert not episodes["next", "violation"].any()
    for episode in episodes.unbind(0):
        before = torch.cat([episode["breaker_state"][:1], episode["next", "breaker_state"][:-1]])
        moved = (episode["next", "breaker_state"] != before).sum(-1)
        assert (moved <= 1).all() and moved.sum() > 0  # one close per step at most, and the teacher restores
    assert float(episodes["next", "reward"].sum(1).min()) > 0

    def closer(group, observation, banned):  # every agent closes its first breaker it may
        n = len(env.group_breakers[group])
        free = [2 * i for i in range(n) if observation[i] < 0.5 and 2 * i not in banned]
        return free[0] if free else env.actions.idle(group, bool(observation[0] > 0.5))

    result = execute(env, closer)  # env.turns: executed taking turns without being asked to
    assert result["violations"] == 0 and result["sequence"]
    for step in result["sequence"]:
        assert sum(label != "stay" for label in step["actions"].values()) == 1
