"""``task=train``: centralized training of independent DQN agents with masks and joint-action repair.

One loop, top to bottom: collect one episode with a TorchRL collector, store each agent's
transitions in its own replay buffer, take gradient steps per agent, advance epsilon (the paper's
exponential schedule per episode), log in batches; at the end, decentralized execution with
OpenDSS checks, results.json and MLflow artifacts (the bookkeeping: :mod:`marl_restore.loops.bookkeeping`).
"""

from __future__ import annotations

import logging
import signal

import torch

from ..config import Config
from ..env import make_env
from ..errors import ConfigError
from ..loops.bookkeeping import RunBook
from ..loops.collection import WorkerCollection
from ..loops.demonstrations import demonstrations
from ..loops.learner import episodes_of, learn_from, make_learner, seed_everything
from ..optimum import optimum_from_config
from ..policies.recipe import resolved
from ..results import run_dir
from ..tracking import Tracker

log = logging.getLogger(__name__)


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


def resumed(cfg: Config):
    """(the checkpoint's config, its path, manifest and state) of ``train.resume``."""
    from ..loops import checkpoint as ckpt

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
    cfg.execution = resolved(cfg.execution)  # recorded in config.yaml: task=evaluate runs it so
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
