"""Batched agents (agent.batched): the stacked, padded networks compute and learn what every agent's
own network does, from the same weights and the same samples."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector

from marl_restore.agents import make_agents
from marl_restore.agents.batched import BatchedDQN, BatchedQValues
from marl_restore.agents.selection import JointEpsilonGreedy
from marl_restore.config import AgentConfig, group_defaults
from marl_restore.env import RestorationEnv


@pytest.fixture(scope="module")
def env():
    return RestorationEnv("ieee13", observation="local")  # two agents, 4 and 5 breakers: padding needed


def collected(env, agents, frames=30):
    """Random masked play (eps=1, the repair on) into every agent's buffer."""
    selector = JointEpsilonGreedy(env.group_names, env.actions.stay, env.is_joint_valid, seed=0)
    policy = TensorDictSequential(*[a.actor for a in agents], selector)
    collector = Collector(env, policy, frames_per_batch=frames, total_frames=frames,
                          auto_register_policy_transforms=False)
    collector.set_seed(0)
    batch = next(iter(collector))
    collector.shutdown()
    for a in agents:
        a.extend(batch)
    return batch


@pytest.mark.parametrize("double_dqn,target_update", [(True, "hard"), (False, "soft")])
def test_batched_forward_and_steps_equal_the_per_agent_ones(env, double_dqn, target_update):
    cfg = group_defaults(AgentConfig, "agent/dqn.yaml", double_dqn=double_dqn, target_update=target_update,
                         k_max=2, batch_size=16, grad_clip=0.5)  # a small clip: the clip is exercised
    torch.manual_seed(0)
    agents = make_agents(env, cfg)
    batch = collected(env, agents)
    batched = BatchedDQN(agents, cfg)
    assert batched.n_actions == [8, 10] and batched.n_obs[0] != batched.n_obs[1]

    # forward: the per-agent masked QValueActor against the batched module
    per_agent = batch.clone()
    for a in agents:
        a.actor(per_agent)
    together = BatchedQValues.of(batched)(batch.clone())
    for g in env.group_names:
        for key in ("action_value", "action", "chosen_action_value"):
            torch.testing.assert_close(together[g, key], per_agent[g, key])

    # five gradient steps from the same samples: losses, weights and target networks agree
    for _ in range(5):
        samples = [a.buffer.sample() for a in agents]
        own = []
        for a, s in zip(agents, samples):
            loss = a.loss(s.clone())["loss"]
            a.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(a.loss.parameters(), cfg.grad_clip)
            a.optimizer.step()
            a.target_updater.step()
            own.append(float(loss.detach()))
        stacked = batched.step(batched.stack_samples(samples))
        torch.testing.assert_close(stacked, torch.tensor(own), rtol=1e-5, atol=1e-6)
    reference = [{k: v.clone() for k, v in a.qnet.state_dict().items()} for a in agents]
    targets = [a.loss.target_value_network_params.clone() for a in agents]
    batched.sync(full=True)
    for a, ref, target in zip(agents, reference, targets):
        for k, v in a.qnet.state_dict().items():
            torch.testing.assert_close(v, ref[k], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(a.loss.target_value_network_params, target, rtol=1e-5, atol=1e-6)
    # the padding stays zero: padded actions and padded inputs never learn
    first, last = batched.params[0], batched.params[-2]
    assert not first[0, :, batched.n_obs[0]:].any() and not last[0, 8:].any() and not batched.params[-1][0, 8:].any()


def test_a_batched_learner_rebuilt_from_its_synced_agents_steps_on_bit_for_bit(env):
    """A resumed batched run: the agents' state (what a checkpoint saves after ``sync(full=True)``) loaded
    into fresh agents and reloaded into a new stack continues with the same steps to the bit."""
    cfg = group_defaults(AgentConfig, "agent/dqn.yaml", k_max=3, batch_size=16)
    torch.manual_seed(0)
    agents = make_agents(env, cfg)
    collected(env, agents)
    batched = BatchedDQN(agents, cfg)
    for _ in range(5):
        batched.update()
    batched.sync(full=True)
    fresh = make_agents(env, cfg)
    for a, b in zip(agents, fresh):
        b.load_state_dict(a.state_dict())
        b.qnet.load_state_dict(a.qnet.state_dict())
        b.buffer.load_state_dict(a.buffer.state_dict())
    again = BatchedDQN(fresh, cfg)
    acting = BatchedQValues.of(again)
    again.reload()
    assert again.counter == batched.counter == 1
    assert all(torch.equal(a, b) for a, b in zip(acting.params(), batched.params))  # the policy acts on them
    for _ in range(4):  # the same samples, then the same steps, the target copy at the fourth included
        rng = torch.get_rng_state()
        batched.update()
        torch.set_rng_state(rng)
        again.update()
    for mine, theirs in zip(batched.params + batched.target, again.params + again.target):
        assert torch.equal(mine, theirs)
