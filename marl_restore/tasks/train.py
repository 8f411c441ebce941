"""``task=train``: centralized training of independent DQN agents with masks and joint-action repair.

One loop, top to bottom: collect one episode with a TorchRL collector, store each agent's
transitions in its own replay buffer, take gradient steps per agent, advance epsilon (the paper's
exponential schedule per episode), log in batches; at the end, decentralized execution with
OpenDSS checks, results.json and MLflow artifacts (the bookkeeping: :mod:`marl_restore.loops.bookkeeping`).
"""

from __future__ import annotations

import logging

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
from .stop import Stopped, StopRequest

log = logging.getLogger(__name__)


def resumed(cfg: Config):
    """(the checkpoint's config, its path, manifest and state) of ``train.resume``."""
    from ..loops import checkpoint as ckpt

    cfg, path, manifest = ckpt.resume_config(cfg)
    if cfg.agent.algorithm != "iql":
        raise ConfigError(f"train.resume: the run trained agent.algorithm={cfg.agent.algorithm}, whose team loss "
                          "checkpoints do not hold; resume continues independent learners (iql) only")
    if cfg.collector.backend != "local":
        raise ConfigError("train.resume: the run collected with collector=ray; resume continues in-process and "
                          "local worker runs only")
    state = ckpt.load_state(path)
    if cfg.collector.workers > 1 and "workers" not in state:
        raise ckpt.CheckpointError(f"train.resume: {path} holds no worker state (written before worker runs resumed)")
    return cfg, path, manifest, state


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
    workers = None if resume is None or "workers" not in state else {**state["workers"], "done": done}
    agents, selector, collector, batched = make_learner(env, cfg, max(cfg.train.episodes - done, 1), workers)
    if teacher is not None:
        for agent in agents:
            agent.demonstrate(teacher, cfg.train.demo_margin, cfg.train.demo_weight)
        if hasattr(batched, "demonstrate"):  # the team learner's joint teacher transitions
            batched.demonstrate(teacher, cfg.train.demo_margin, cfg.train.demo_weight)
    pool = collector if isinstance(collector, WorkerCollection) else None
    book = RunBook(cfg, env, agents, selector, optimum, run_dir(), batched, pool)
    if resume is not None:
        book.restore(path, manifest, state)
        if pool is not None:
            pool.push()  # the restored weights and epsilon to the workers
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
                rows, first = episodes_of(batch), episode
                for row in rows[:cfg.train.episodes - episode]:
                    episode += 1
                    selector.step(episode)
                    tracker.log(book.record(episode, row, losses, per_batch=len(rows)), step=episode)
                    if episode % cfg.train.log_every == 0:
                        tracker.flush()
                    book.lap("logging")
                every = cfg.train.checkpoint_every  # at a batch's end: a checkpoint holds whole batches
                if stop.requested or (every and episode // every > first // every):
                    book.checkpoint(episode)
                book.lap("checkpoint")
                if pool is not None:
                    pool.push()  # the new weights and epsilon to the workers
                stop.check()
            collector.shutdown()
            results = book.finish()
        except BaseException as exc:
            book.fail(exc, tracker)
            if isinstance(exc, Stopped):
                exc.note = f"run {cfg.experiment_name} interrupted at episode {episode}" + (
                    f"; checkpoint of episode {book.checkpoint_episode} kept (train.resume={book.out} continues)"
                    if book.last_checkpoint is not None else "")
            raise
        try:
            book.save(tracker)
        except BaseException as exc:  # a full disk at the end: the status tag says failed, as MLflow does
            book.fail(exc, tracker)
            raise
    if tracker.fallback:
        results["tracking_fallback"] = tracker.fallback
    log.info(book.summary())
    return results
