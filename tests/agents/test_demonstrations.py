"""Teacher demonstrations (train.demonstrations): the teacher's episodes are real env episodes that
reach the teacher's own answer without a violation, on scenarios of their own split; the margin loss
teaches an agent the teacher's actions; batched and per-agent demonstration losses agree."""

from __future__ import annotations

import pytest
import torch

from marl_restore.agents import make_agents
from marl_restore.agents.batched import BatchedDQN
from marl_restore.config import compose
from marl_restore.env import make_env, sampler
from marl_restore.grid.scenario import draw_scenario
from marl_restore.loops.demonstrations import demonstrations
from marl_restore.policies.greedy import greedy_plan


@pytest.fixture(scope="module")
def setup(shared_grid):
    cfg = compose(["+experiment=ieee13_scenarios", "env.communication=none", "agent.algorithm=iql", "train.refusals=true", "train.demonstrations=6", "agent.network=mlp", "train.teacher=greedy"])
    env = make_env(cfg, shared_grid("ieee13"))
    return cfg, env, demonstrations(env, cfg)


def reach_the_teachers_answers(cfg, env, episodes, plan) -> None:
    """Every episode ends where ``plan`` (the teacher) does on its teacher-split scenario, without a violation."""
    assert not episodes["next", "violation"].any()
    for i in range(episodes.shape[0]):
        draw_scenario(env.grid, sampler(cfg, "teacher", cfg.seed), i)
        assert float(episodes[i, -1]["next", "restored_weighted"]) == pytest.approx(
            plan(env.grid)["restored_weighted"], rel=1e-6)


def test_demonstrations_reach_the_teachers_answer_on_their_own_split(setup):
    cfg, env, episodes = setup
    assert episodes.shape == (6, env.horizon)
    reach_the_teachers_answers(cfg, env, episodes, greedy_plan)
    teacher = sampler(cfg, "teacher", cfg.seed)
    for i in range(6):
        for g in env.group_names:
            steps = episodes[i][g]
            chosen = steps["action_mask"].gather(-1, steps["action"].unsqueeze(-1))
            assert chosen.all()  # the masks (the env's own) allow every demonstrated action
            assert steps["demo_alternatives"].gather(-1, steps["action"].unsqueeze(-1)).all()
    # teacher scenarios are neither training nor test ones
    for split in ("train", "test"):
        other = draw_scenario(env.grid, sampler(cfg, split, cfg.seed), 0)
        assert other != draw_scenario(env.grid, teacher, 0)
    again = demonstrations(env, cfg)  # deterministic, so a resumed run rebuilds the same ones
    assert torch.equal(again[env.group_names[0], "action"], episodes[env.group_names[0], "action"])


@pytest.mark.slow  # hundreds of updates on demonstrations: about a minute on 2 cores
def test_margin_loss_teaches_the_teachers_actions(setup):
    cfg, env, episodes = setup
    torch.manual_seed(0)
    agent = make_agents(env, cfg.agent)[0]
    agent.demonstrate(episodes, margin=0.1, weight=1.0)
    steps = agent.demos.storage.get(slice(None))
    agree = lambda: float((agent.qnet(steps[agent.obs_key]).masked_fill(  # noqa: E731
        ~steps[agent.name, "demo_alternatives"], -torch.inf).argmax(-1) == steps[agent.action_key]).float().mean())
    before = float(agent.margin_loss(steps).detach())
    for _ in range(300):
        loss = agent.margin_loss(agent.demos.sample())
        agent.optimizer.zero_grad()
        loss.backward()
        agent.optimizer.step()
    assert float(agent.margin_loss(steps).detach()) < 0.2 * before
    assert agree() > 0.9


def test_batched_demonstration_losses_equal_the_per_agent_ones(setup):
    cfg, env, episodes = setup
    torch.manual_seed(0)
    agents = make_agents(env, cfg.agent)
    for a in agents:
        a.demonstrate(episodes, margin=0.05, weight=1.0)
    batched = BatchedDQN(agents, cfg.agent)
    samples = [a.demos.sample() for a in agents]
    stacked = batched.margin_losses(batched.stack_samples(samples, demos=True))
    torch.testing.assert_close(stacked, torch.stack([a.margin_loss(s) for a, s in zip(agents, samples)]))


def test_the_multi_ranking_teacher_is_followed_to_its_own_answer(shared_grid):
    from marl_restore.policies import greedy_multi_plan

    cfg = compose(["+experiment=ieee13_scenarios", "env.communication=none", "agent.algorithm=iql", "train.refusals=true", "train.demonstrations=3", "agent.network=mlp",
                   "train.teacher=greedy_multi"])
    env = make_env(cfg, shared_grid("ieee13"))
    reach_the_teachers_answers(cfg, env, demonstrations(env, cfg), greedy_multi_plan)
