"""Worker processes (collector.workers): the selection and the joint repair run in each worker's env,
so one worker reproduces the in-process collector exactly, and two workers collect valid episodes of
distinct scenarios."""

from __future__ import annotations

import pytest
import torch

from marl_restore.agents import make_agents
from marl_restore.agents.batched import BatchedDQN
from marl_restore.config import compose
from marl_restore.env import make_env
from marl_restore.loops.collection import WorkerCollection, make_selector
from marl_restore.loops.learner import episodes_of, learn_from, make_learner, seed_everything

KEYS = ["repair_rounds", "breaker_state", ("next", "reward"), ("next", "violation")]


def collect(cfg, episodes: int, workers: bool) -> list:
    """Episodes of train.py's loop (learning between batches) in-process or through WorkerCollection."""
    seed_everything(cfg.seed)
    env = make_env(cfg)
    if workers:  # the worker path even for one worker
        agents = make_agents(env, cfg.agent)
        batched = BatchedDQN(agents, cfg.agent)
        selector = make_selector(env, cfg, cfg.seed)
        collector = WorkerCollection(env, cfg, agents, batched, selector, episodes)
    else:
        agents, selector, collector, batched = make_learner(env, cfg, episodes)
    out, episode = [], 0
    try:
        for batch in collector:
            learn_from(batch, agents, cfg.train, env.penalty, batched)
            for row in episodes_of(batch):
                episode += 1
                selector.step(episode)
                out.append(row.select(*KEYS, *[(g, "action") for g in env.group_names]).clone())
            if workers:
                collector.push()
    finally:
        collector.shutdown()
    return out


OVERRIDES = ["+experiment=ieee13_scenarios", "env.communication=none", "agent.algorithm=iql", "train.refusals=true", "collector.overlap=false", "agent.network=mlp", "train.warmup_frames=10",
             "train.eps_decay=1.0", "train.updates_per_episode=3", "train.eps_max=0.5", "train.demonstrations=3"]  # greedy steps too: the weight sync counts


def test_one_worker_gives_the_in_process_results_exactly():
    cfg = compose(OVERRIDES)
    here, there = collect(cfg, 4, False), collect(cfg, 4, True)
    assert len(here) == len(there) == 4
    for a, b in zip(here, there):
        for key in a.keys(True, True):
            assert torch.equal(a[key], b[key]), key


@pytest.mark.slow  # two spawned workers: ~40 s on 2 cores
def test_two_workers_collect_valid_episodes_of_distinct_scenarios():
    cfg = compose(OVERRIDES + ["collector.workers=2"])
    episodes = collect(cfg, 4, True)
    assert len(episodes) == 4
    assert not any(bool(e["next", "violation"].any()) for e in episodes)  # masks + repair held in the workers
    # worker 0 draws scenarios 0, 2, ...; worker 1 draws 1, 3, ...: the first pair is not one scenario twice
    assert not torch.equal(episodes[0]["next", "reward"], episodes[1]["next", "reward"])
