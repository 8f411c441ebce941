"""The learner the training loop (:mod:`marl_restore.tasks.train`) drives: agents, the collection policy
and its collector, and one episode's gradient steps."""

from __future__ import annotations

import logging
import random

import numpy as np
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector

from ..agents import make_agents
from ..agents.batched import BatchedDQN, BatchedQValues
from ..agents.mixing import MixingLearner
from ..config import Config, TrainConfig
from .collection import WorkerCollection, make_selector

log = logging.getLogger(__name__)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def make_learner(env, cfg: Config, episodes: int | None = None, workers: dict | None = None):
    """Agents, the epsilon-greedy selector (the paper's repair when masked), the collection policy and
    a collector of one episode per batch, ``episodes`` of them (default ``train.episodes``); with
    ``agent.batched`` the agents' networks stacked (:class:`BatchedDQN`, also the policy's forward),
    else None; with ``agent.algorithm=vdn`` the team learner (:class:`MixingLearner`) in its place.
    ``workers``: a resumed run's worker state (:class:`WorkerCollection`)."""
    tcfg = cfg.train
    agents = make_agents(env, cfg.agent)
    batched = BatchedDQN(agents, cfg.agent) if cfg.agent.batched else None
    if cfg.agent.algorithm != "iql":  # one team loss over the agents' own networks
        batched = MixingLearner(agents, env, cfg.agent)
    selector = make_selector(env, cfg, cfg.seed)
    episodes = tcfg.episodes if episodes is None else episodes
    if cfg.collector.workers > 1 or cfg.collector.backend != "local":  # the selector runs beside each worker's env
        return agents, selector, WorkerCollection(env, cfg, agents, batched, selector, episodes, workers), batched
    q_values = [BatchedQValues.of(batched)] if isinstance(batched, BatchedDQN) else [a.actor for a in agents]
    policy = TensorDictSequential(*q_values, selector)
    collector = Collector(env, policy, frames_per_batch=env.horizon, total_frames=episodes * env.horizon,
                          auto_register_policy_transforms=False)
    collector.set_seed(cfg.seed)
    return agents, selector, collector, batched


def episodes_of(batch) -> list:
    """The episodes of a collected batch: [horizon] in-process, [workers, horizon] from workers."""
    return list(batch.unbind(0)) if batch.ndim == 2 else [batch]


def learn_from(batch, agents, tcfg: TrainConfig, penalty: float, batched: BatchedDQN | None = None) -> dict[str, float]:
    """One collected episode into every agent's buffer (with its refused actions when
    ``train.refusals``), then ``updates_per_episode`` gradient steps per agent once the buffers hold
    ``warmup_frames`` (with ``batched``: every agent's step in one call, the weights then written back
    into the agents), per episode in the batch; the last loss per agent (empty before)."""
    if isinstance(batched, MixingLearner):
        batched.extend(batch)
    else:
        for agent in agents:
            agent.extend(batch, penalty if tcfg.refusals else None)
    losses = {}
    if len((batched if isinstance(batched, MixingLearner) else agents[0]).buffer) >= tcfg.warmup_frames:
        for _ in range(tcfg.updates_per_episode * (batch.shape[0] if batch.ndim == 2 else 1)):
            if batched is not None:
                losses = batched.update()
                continue
            for agent in agents:
                losses[agent.name] = agent.update()
        if batched is not None:
            batched.sync()
    return losses
