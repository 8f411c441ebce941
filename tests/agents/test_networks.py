"""The breaker-wise Q-network: each breaker scored from its own features, its subtree and the agent's DERs."""

import pytest
import torch

from marl_restore.agents import make_agents
from marl_restore.agents.networks import BreakerQNet
from marl_restore.config import compose
from marl_restore.env import RestorationEnv
from marl_restore.errors import ConfigError

PARENTS = [-1, 0, 1, 2, 2]  # IEEE123's mg2: a chain 0 <- 1 <- 2 with two leaves 3 and 4 behind 2


def observation(n=5, d=1, **changes):
    parts = {"status": torch.zeros(n), "out": torch.zeros(n), "demand": torch.full((n,), 0.2),
             "weight": torch.full((n,), 0.1), "available": torch.ones(d), "output": torch.full((d,), 0.5),
             "phase": torch.full((d,), 0.4)}
    for key, (i, v) in changes.items():
        parts[key][i] = v
    return torch.cat(list(parts.values()))


def test_layout_gives_each_breaker_its_subtree_and_parent():
    net = BreakerQNet(PARENTS, n_ders=1, hidden=[8])
    assert net.subtree[0].tolist() == [1, 1, 1, 1, 1] and net.subtree[2].tolist() == [0, 0, 1, 1, 1]
    assert net.subtree[3].tolist() == [0, 0, 0, 1, 0] and net.edge.tolist() == [1, 0, 0, 0, 0]


def test_a_breaker_is_scored_from_its_own_features_its_subtree_and_the_agents_ders():
    torch.manual_seed(0)
    net = BreakerQNet(PARENTS, n_ders=1, hidden=[16])
    base = net(observation())
    assert base.shape == (2 * 5,)
    leaf = net(observation(demand=(4, 0.9)))  # leaf 4's demand: in the subtrees of 0, 1, 2 and 4, not 3's
    changed = (leaf - base).abs()[:10].view(5, 2).sum(-1) > 1e-7
    assert changed.tolist() == [True, True, True, False, True]
    loaded = net(observation(output=(0, 0.95)))  # the island's loading reaches every breaker
    assert ((loaded - base).abs()[:10].view(5, 2).sum(-1) > 1e-7).all()
    batch = torch.stack([observation(), observation(demand=(4, 0.9))])
    assert torch.allclose(net(batch), torch.stack([base, leaf]), atol=1e-6)


def test_agents_with_breaker_networks_learn_through_dqn_loss():
    cfg = compose(["+experiment=ieee13_scenarios", "env.communication=none", "agent.algorithm=iql", "train.refusals=true", "agent.network=breakers", "agent.batched=false"])
    env = RestorationEnv("ieee13", cfg.env)
    agents = make_agents(env, cfg.agent)
    rollout = env.rollout(env.horizon)
    for agent in agents:
        assert isinstance(agent.qnet, BreakerQNet)
        agent.buffer.extend(rollout.select(*agent.keys))
        before = [p.detach().clone() for p in agent.qnet.parameters()]
        loss = agent.loss(agent.buffer.sample(4))["loss"]
        agent.optimizer.zero_grad()
        loss.backward()
        agent.optimizer.step()
        assert torch.isfinite(loss) and any((p - b).abs().sum() > 0 for p, b in zip(agent.qnet.parameters(), before))


@pytest.mark.parametrize("overrides, message", [
    (["agent.network=breakers", "agent.batched=true"], "agent.batched"),
    (["agent.network=breakers", "env.observation=paper"], "env.observation=local"),
    (["agent.network=breakers", "collector.workers=2"], "collector: worker collectors ship MLP weights only"),
])
def test_a_breaker_network_without_what_it_needs_is_one_config_error(overrides, message):
    with pytest.raises(ConfigError, match=message):
        cfg = compose(["+experiment=ieee13_scenarios", "env.communication=none", "agent.algorithm=iql", "train.refusals=true", *overrides])
        make_agents(RestorationEnv("ieee13", cfg.env), cfg.agent)
