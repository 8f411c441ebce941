"""Centralized training of independent DQN agents with masks and joint-action repair.

One loop, top to bottom: collect one episode with a TorchRL collector, store each agent's
transitions in its own replay buffer, take gradient steps per agent, advance epsilon (the paper's
exponential schedule per episode), log in batches; at the end, decentralized execution with
OpenDSS checks, results.json and MLflow artifacts (the bookkeeping: :mod:`.bookkeeping`).
"""

from __future__ import annotations

import logging
import random
import signal

import numpy as np
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector

from ..agents import make_agents
from ..agents.batched import BatchedDQN, BatchedQValues
from ..env import make_env
from ..config import Config, TrainConfig
from ..errors import ConfigError
from ..optimum import optimum_from_config
from ..results import run_dir
from ..tracking import Tracker
from .bookkeeping import RunBook
from .collection import WorkerCollection, make_selector
from .demonstrations import demonstrations

log = logging.getLogger(__name__)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class StopRequest:
    """Ctrl-C, or SIGTERM from SLURM / docker stop: finish the episode, then end marked
    interrupted with the checkpoints kept. A second signal stops at once."""

    def __init__(self):
        self.requested = False
        try:
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, self._handler)
        except ValueError:  # not the main thread
            pass

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt(f"signal {signum}")
        self.requested = True

    def check(self) -> None:
        if self.requested:
            raise KeyboardInterrupt("SIGTERM")


def make_learner(env, cfg: Config, episodes: int | None = None):
    """Agents, the epsilon-greedy selector (the paper's repair when masked), the collection policy and
    a collector of one episode per batch, ``episodes`` of them (default ``train.episodes``); with
    ``agent.batched`` the agents' networks stacked (:class:`BatchedDQN`, also the policy's forward),
    else None."""
    tcfg = cfg.train
    agents = make_agents(env, cfg.agent)
    batched = BatchedDQN(agents, cfg.agent) if cfg.agent.batched else None
    selector = make_selector(env, cfg, cfg.seed)
    episodes = tcfg.episodes if episodes is None else episodes
    if cfg.collector.workers > 1 or cfg.collector.backend != "local":  # the selector runs in each worker's env
        if cfg.agent.network != "mlp":
            raise ConfigError(f"collector: worker collectors ship MLP weights only, not agent.network={cfg.agent.network}")
        return agents, selector, WorkerCollection(env, cfg, agents, batched, selector, episodes), batched
    q_values = [BatchedQValues.of(batched)] if batched else [a.actor for a in agents]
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
    for agent in agents:
        agent.extend(batch, penalty if tcfg.refusals else None, penalty if tcfg.conflicts else None)
    losses = {}
    if len(agents[0].buffer) >= tcfg.warmup_frames:
        for _ in range(tcfg.updates_per_episode * (batch.shape[0] if batch.ndim == 2 else 1)):
            if batched is not None:
                losses = batched.update()
                continue
            for agent in agents:
                losses[agent.name] = agent.update()
        if batched is not None:
            batched.sync()
    return losses


def resumed(cfg: Config):
    """(the checkpoint's config, its path, manifest and state) of ``train.resume``."""
    from . import checkpoint as ckpt

    cfg, path, manifest = ckpt.resume_config(cfg)
    if cfg.agent.batched or cfg.collector.workers > 1 or cfg.collector.backend != "local":
        raise ConfigError("train.resume: the run trained with agent.batched=true or worker collectors; resume "
                          "continues per-agent, in-process runs only")
    return cfg, path, manifest, ckpt.load_state(path)


def train_task(cfg: Config) -> dict:
    """Train (or, with ``train.resume``, continue a run from its newest good checkpoint), then evaluate.
    A stop request ends the episode, writes a checkpoint and ends the run interrupted (MLflow KILLED)."""
    resume = resumed(cfg) if cfg.train.resume else None
    if resume is not None:
        cfg, path, manifest, state = resume
    stop = StopRequest()
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.train.torch_threads)
    env = make_env(cfg)
    optimum = optimum_from_config(env.grid, cfg)
    done = 0 if resume is None else int(manifest["episode"])
    if resume is not None:  # the new collector's first reset redraws the episode the checkpoint stands in
        env.episode_index = max(0, int(state["env"]["episode_index"]) - 1)
    teacher = demonstrations(env, cfg)  # before the collector's first reset; deterministic, so a resume rebuilds them
    agents, selector, collector, batched = make_learner(env, cfg, episodes=max(cfg.train.episodes - done, 1))
    if teacher is not None:
        for agent in agents:
            agent.demonstrate(teacher, cfg.train.demo_margin, cfg.train.demo_weight)
    book = RunBook(cfg, env, agents, selector, optimum, run_dir(), batched)
    if resume is not None:
        book.restore(path, manifest, state)
        if state["env"]["t"]:  # mid-episode: the collector carries on from the restored env state
            collector._carrier.update(env._observe(False))
        log.info("resuming %s from %s (episode %d of %d)", cfg.experiment_name, path, done, cfg.train.episodes)
    with Tracker(cfg, experiment=env.grid.spec.name, run_name=cfg.experiment_name, tags=book.tags,
                 directory=book.out, resume=None if resume is None else manifest) as tracker:
        book.results.update(mlflow_run_id=tracker.run_id, tracking_uri=tracker.uri)
        if resume is not None:
            book.restore_rng()  # last, so nothing of the set-up draws from them
        book.start_clock()
        try:
            episode = done
            for batch in (collector if done < cfg.train.episodes else ()):
                book.lap("collect")
                losses = learn_from(batch, agents, cfg.train, env.penalty, batched)
                book.lap("update")
                rows = episodes_of(batch)
                for row in rows[:cfg.train.episodes - episode]:
                    episode += 1
                    selector.step(episode)
                    tracker.log(book.record(episode, row, losses, per_batch=len(rows)), step=episode)
                    if episode % cfg.train.log_every == 0:
                        tracker.flush()
                    book.lap("logging")
                    if stop.requested or (cfg.train.checkpoint_every and episode % cfg.train.checkpoint_every == 0):
                        book.checkpoint(episode)
                    book.lap("checkpoint")
                if isinstance(collector, WorkerCollection):
                    collector.push()  # the new weights and epsilon to the workers
                stop.check()
            collector.shutdown()
            results = book.finish()
        except BaseException as exc:
            book.fail(exc, tracker)
            raise
        book.save(tracker)
    if tracker.fallback:
        results["tracking_fallback"] = tracker.fallback
    log.info(book.summary())
    return results
