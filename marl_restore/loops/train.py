"""Centralized training of independent DQN agents with masks and joint-action repair.

One loop, top to bottom: collect one episode with a TorchRL collector, store each agent's
transitions in its own replay buffer, take gradient steps per agent, decay epsilon (the paper's
exponential schedule per episode), log in batches; at the end, decentralized execution with
OpenDSS checks, results.json and MLflow artifacts.
"""

from __future__ import annotations

import copy
import random
import signal
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from tqdm import tqdm

from ..agents import JointEpsilonGreedy, make_agents
from ..build import make_env
from ..config import Config, TrainConfig
from ..figures import sequence_csv, sequence_plot, training_curve
from ..optimum import optimum_from_config
from ..results import run_dir, write_results
from ..tracking import Tracker
from .evaluate import decentralized_rollout


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def save_checkpoint(directory: Path, agents, episode: int, selector) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    for agent in agents:
        agent.save(directory / f"{agent.name}.pt")
        agent.buffer.dumps(directory / f"{agent.name}_buffer")
    torch.save({"episode": episode, "selector_rng": selector.generator.get_state(), "epsilon": selector.eps,
                "torch_rng": torch.get_rng_state(), "numpy_rng": np.random.get_state(),
                "python_rng": random.getstate()}, directory / "trainer.pt")
    return directory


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
    a collector of one episode per batch, ``episodes`` of them (default ``train.episodes``)."""
    tcfg = cfg.train
    agents = make_agents(env, cfg.agent)
    repair = env.is_joint_valid if (env.masked and tcfg.repair) else None
    selector = JointEpsilonGreedy(env.group_names, env.actions.stay, repair, seed=cfg.seed,
                                  schedule=(tcfg.eps_max, tcfg.eps_min, tcfg.eps_decay), exploration=tcfg.exploration)
    policy = TensorDictSequential(*[a.actor for a in agents], selector)
    episodes = tcfg.episodes if episodes is None else episodes
    collector = Collector(env, policy, frames_per_batch=env.horizon, total_frames=episodes * env.horizon,
                          auto_register_policy_transforms=False)
    collector.set_seed(cfg.seed)
    return agents, selector, collector


def learn_from(batch, agents, tcfg: TrainConfig) -> dict[str, float]:
    """One collected episode into every agent's buffer, then ``updates_per_episode`` gradient steps
    per agent once the buffers hold ``warmup_frames``; the last loss per agent (empty before)."""
    for agent in agents:
        agent.extend(batch)
    losses = {}
    if len(agents[0].buffer) >= tcfg.warmup_frames:
        for _ in range(tcfg.updates_per_episode):
            for agent in agents:
                losses[agent.name] = agent.update()
    return losses


def train_task(cfg: Config) -> dict:
    stop = StopRequest()
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.train.torch_threads)
    tcfg = cfg.train
    env = make_env(cfg)
    grid = env.grid
    optimum = optimum_from_config(grid, cfg)
    agents, selector, collector = make_learner(env, cfg)

    out = run_dir()
    name = cfg.experiment_name
    tags = {"feeder": grid.spec.name, "coupling": grid.spec.coupling, "agents": len(agents),
            "masked": env.masked, "single_agent": env.single_agent, "seed": cfg.seed, "experiment": name}
    results = {
        "task": "train", "experiment": name, "feeder": grid.spec.name, "coupling": grid.spec.coupling,
        "seed": cfg.seed, "agents": len(agents), "masked": env.masked, "single_agent": env.single_agent,
        "method": optimum["method"], "available_kw": grid.available_kw,
        "optimum_weighted": optimum["optimum_weighted"], "optimum_kw": optimum["optimum_kw"],
        "optimum_rated_kw": optimum["optimum_rated_kw"],
        "optimum_pct_of_generation": optimum["optimum_pct_of_generation"],
        "optimum_closed_breakers": optimum["closed_breakers"], "status": "running", "episodes": 0,
    }
    history: list[dict] = []
    violations_train, frames, converged_at, best = 0, 0, None, None
    start = time.perf_counter()
    with Tracker(cfg, experiment=grid.spec.name, run_name=name, tags=tags) as tracker:
        results["mlflow_run_id"] = tracker.run_id
        try:
            bar = tqdm(total=tcfg.episodes, desc=name, unit="ep", file=sys.stderr, disable=not tcfg.progress, mininterval=1.0)
            tick = time.perf_counter()
            for episode, batch in enumerate(collector, start=1):
                losses = learn_from(batch, agents, tcfg)
                frames += batch.numel()
                selector.step(episode)
                nxt = batch["next"]
                violations = int(nxt["violation"].sum())
                violations_train += violations
                row = {"episode": episode, "return": float(nxt["reward"].sum()),
                       "restored_kw": float(nxt["restored_kw"][-1]),
                       "restored_weighted": float(nxt["restored_weighted"][-1]),
                       "violations": violations, "epsilon": selector.eps,
                       "repair_rounds": float(batch["repair_rounds"].float().mean()),
                       "frames_per_s": batch.numel() / (time.perf_counter() - tick)}
                tick = time.perf_counter()
                row["restored_pct"] = 100.0 * row["restored_weighted"] / grid.available_kw
                if episode % tcfg.eval_every == 0 or episode == tcfg.episodes:
                    check = decentralized_rollout(env, agents, fresh=False)
                    greedy = check["restored_weighted"]
                    row["greedy_weighted"] = greedy
                    row["greedy_violations"] = check["violations_eval"]
                    row["greedy_gap"] = 1.0 - greedy / optimum["optimum_weighted"] if optimum["optimum_weighted"] else 0.0
                    if converged_at is None and row["greedy_gap"] <= tcfg.target_gap and not check["violations_eval"]:
                        converged_at = episode
                    score = (-check["violations_eval"], greedy)
                    if tcfg.keep_best and (best is None or score >= best[0]):  # ties: the later policy
                        best = (score, episode, [copy.deepcopy(a.qnet.state_dict()) for a in agents])
                history.append(row)
                results["episodes"] = episode
                tracker.log({**{k: v for k, v in row.items() if k != "episode"},
                             **{f"loss_{k}": v for k, v in losses.items()}}, step=episode)
                if episode % tcfg.log_every == 0:
                    tracker.flush()
                if tcfg.checkpoint_every and episode % tcfg.checkpoint_every == 0:
                    save_checkpoint(out / "checkpoints", agents, episode, selector)
                stop.check()
                bar.update(1)
                bar.set_postfix(ret=f"{row['return']:.2f}", restored=f"{row['restored_pct']:.1f}%",
                                eps=f"{selector.eps:.3f}")
            bar.close()
            collector.shutdown()
            train_seconds = time.perf_counter() - start

            save_checkpoint(out / "checkpoints", agents, results["episodes"], selector)  # resumable state
            final = decentralized_rollout(env, agents, fresh=False)
            selected_episode = results["episodes"]
            if best is not None and best[0] > (-final["violations_eval"], final["restored_weighted"]):
                selected_episode = best[1]
                for agent, weights in zip(agents, best[2]):
                    agent.qnet.load_state_dict(weights)
            for agent in agents:  # the executed policy: Q-network weights only
                agent.save_policy(out / "policy" / f"{agent.name}.pt")
            evaluation = decentralized_rollout(env, agents, fresh=True)
            timings = [evaluation["solution_seconds"]] + [  # the same greedy sequence, timed again
                decentralized_rollout(env, agents, fresh=True)["solution_seconds"] for _ in range(tcfg.solution_repeats - 1)]
            gap = 1.0 - evaluation["restored_weighted"] / optimum["optimum_weighted"] if optimum["optimum_weighted"] else 0.0
            results.update({
                "restored_kw": evaluation["restored_kw"],
                "restored_weighted": evaluation["restored_weighted"],
                "restored_rated_kw": evaluation["restored_rated_kw"],
                "restored_pct_of_generation": evaluation["restored_pct_of_generation"],
                "optimality_gap": gap,
                "violations_train": violations_train,
                "violations_eval": evaluation["violations_eval"],
                "episodes_to_converge": converged_at,
                "selected_episode": selected_episode,
                "final_policy_weighted": final["restored_weighted"],
                "frames": frames,
                "train_seconds": train_seconds,
                "solution_seconds": statistics.median(timings),
                "closed_breakers": evaluation["closed_breakers"],
                "sequence": evaluation["sequence"],
                "status": "complete",
            })
        except BaseException as exc:
            results["status"] = "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed"
            results["error"] = f"{type(exc).__name__}: {exc}"
            results["violations_train"] = violations_train
            write_results(results, out)
            tracker.set_tags({"status": results["status"]})
            tracker.artifact(out / "results.json")
            raise
        title = f"{name} (seed {cfg.seed})"
        OmegaConf.save(OmegaConf.structured(cfg), out / "config.yaml")
        write_results(results, out)
        artifacts = [out / "config.yaml", out / "results.json",
                     training_curve(history, optimum["optimum_weighted"], out / "training_curve.png", title),
                     sequence_csv(results["sequence"], out / "sequence.csv"),
                     sequence_plot(results["sequence"], grid.available_kw, optimum["optimum_rated_kw"],
                                   out / "sequence.png", title)]
        for path in artifacts:
            tracker.artifact(path)
        tracker.artifact(out / "checkpoints", "checkpoints")
        tracker.artifact(out / "policy", "policy")
        tracker.log_final(results)
        tracker.set_tags({"status": "complete"})
    print(f"{name}: restored {results['restored_weighted']:.1f} weighted | {results['restored_rated_kw']:.1f} kW rated "
          f"({results['restored_pct_of_generation']:.2f}% of {grid.available_kw:.0f} kW), "
          f"verified optimum {optimum['optimum_weighted']:.1f} weighted | {optimum['optimum_rated_kw']:.1f} kW rated "
          f"({optimum['method']}), "
          f"gap {results['optimality_gap']:.4f}, violations train/eval {violations_train}/"
          f"{results['violations_eval']}, {results['train_seconds']:.1f} s")
    return results
