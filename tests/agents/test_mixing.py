"""The team learner (agent.algorithm=vdn: TorchRL's QMixerLoss over the agents' own Q-networks): it
train the networks the decentralized policy executes, VDN's team value is the sum of the agents', the
island margin ranks the teacher's close above every rival close of its island, bad combinations are one line."""

import pytest
import torch

from marl_restore.config import compose
from marl_restore.env import make_env
from marl_restore.loops.demonstrations import demonstrations
from marl_restore.loops.learner import learn_from, make_learner

BASE = ["+experiment=ieee13_scenarios", "train.refusals=false", "env.communication=island", "train.warmup_frames=8",
        "train.updates_per_episode=4"]


def learner_of(*overrides):
    cfg = compose([*BASE, *overrides])
    env = make_env(cfg)
    return cfg, env, make_learner(env, cfg, 2)


def test_the_team_loss_trains_the_agents_own_networks():
    cfg, env, (agents, _, collector, learner) = learner_of("agent.algorithm=vdn")
    before = [[p.detach().clone() for p in a.qnet.parameters()] for a in agents]
    for batch in collector:
        losses = learn_from(batch, agents, cfg.train, env.penalty, learner)
    assert set(losses) == {"team"} and torch.isfinite(torch.tensor(losses["team"]))
    for agent, old in zip(agents, before):  # every agent's executed network moved
        assert any(not torch.equal(p, q) for p, q in zip(agent.qnet.parameters(), old))


def test_vdn_team_value_is_the_sum_of_the_agents_chosen_values():
    cfg, env, (agents, _, collector, learner) = learner_of("agent.algorithm=vdn")
    steps = learner.joint(next(iter(collector)))
    td = steps.clone()
    learner.loss.local_value_network(td)
    learner.loss.mixer_network(td)
    chosen = torch.stack([agents[i].qnet(td["agents", "observation"][:, i, :learner.n_obs[i]]).gather(
        -1, td["agents", "action"][:, i:i + 1]) for i in range(len(agents))], 1)  # the env's own greedy action
    assert torch.allclose(td["chosen_action_value"], chosen.sum(1), atol=1e-5)


def test_island_margin_is_zero_only_when_the_teachers_close_outbids_every_rival():
    cfg, env, (agents, _, _, learner) = learner_of("agent.algorithm=vdn", "train.demonstrations=3")
    teacher = demonstrations(env, cfg)
    for agent in agents:
        agent.demonstrate(teacher, cfg.train.demo_margin, cfg.train.demo_weight)
    learner.demonstrate(teacher, cfg.train.demo_margin, cfg.train.demo_weight)
    demo = learner.joint(teacher)
    acting = demo["agents", "demo_askable"].gather(-1, demo["agents", "action"].unsqueeze(-1)).squeeze(-1)
    assert acting.any() and (acting.sum(-1) <= 1).all()  # one island: at most one teacher close per step
    assert learner.island_margin(demo) >= 0
    with torch.no_grad():  # a network that scores the teacher's closes far above everything else
        wanted = {i: demo["agents", "action"][acting[:, i], i] for i in range(len(agents))}
        original = learner.stacked.forward

        def rigged(obs):
            q = original(obs).detach().clone() * 0.0
            q[..., :] = -1.0
            rows = torch.arange(q.shape[0])
            for i in wanted:
                q[rows[acting[:, i]], i, wanted[i]] = 10.0
            return q

        learner.stacked.forward = rigged
        assert float(learner.island_margin(demo)) == 0.0
        learner.stacked.forward = lambda obs: original(obs).detach() * 0.0  # every close equal: the margin is owed
        assert float(learner.island_margin(demo)) == pytest.approx(cfg.train.demo_margin)


@pytest.mark.parametrize("overrides, problem", [
    (["agent.algorithm=vdn", "agent.batched=true"], "agent.batched"),
    (["agent.algorithm=vdn", "train.refusals=true"], "train.refusals"),
    (["agent.algorithm=vdn", "env.single_agent=true"], "agent.algorithm"),
])
def test_team_learner_settings_that_cannot_run_are_one_line(tmp_path, marl_cli, overrides, problem):
    done = marl_cli(tmp_path, "+experiment=ieee13_scenarios", *overrides)
    assert done.returncode != 0 and problem in done.stderr and done.stderr.count("error:") == 1
