"""The bookkeeping of one training run, so that the training loop reads top to bottom: per-episode
metrics, the periodic check of the learned policy without exploration with the best-checked policy kept, checkpoints, the
final decentralized evaluation, results.json and the run's artifacts.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import logging
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf
from tqdm import tqdm

from ..config import Config
from ..optimum import feeder_file_digests
from ..grid.scenario import Scenario, draw_scenario
from ..viz.figures import sequence_csv, sequence_plot, training_curve
from ..errors import OutputError
from ..results import write_results
from ..policies import LearnedPolicy
from ..policies.recipe import executor
from . import checkpoint as ckpt

log = logging.getLogger(__name__)


def case_fingerprint(grid) -> str:
    """SHA-256 of the parsed spec (not the path it came from) and the feeder files on disk: a checkpoint
    resumes only on the case it was trained on."""
    spec = dataclasses.asdict(grid.spec)
    del spec["source"]
    data = {"spec": spec, "feeder_files": feeder_file_digests(grid)}
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()


FINAL = ("restored_weighted", "restored_kw", "restored_rated_kw", "restored_pct_of_generation", "optimality_gap",
         "violations_train", "violations_eval", "rejected_eval", "episodes", "episodes_to_converge", "selected_episode",
         "final_policy_value", "frames", "train_seconds", "solution_seconds", "optimum_weighted", "optimum_kw",
         "optimum_rated_kw", "optimum_pct_of_generation")  # results.json keys logged as final/<key>


class RunBook:
    """Everything a training run records beside learning; ``results`` is its results.json."""

    def __init__(self, cfg: Config, env, agents, selector, optimum: dict, out: Path, batched=None, workers=None):
        self.cfg, self.env, self.agents, self.selector, self.optimum, self.out = cfg, env, agents, selector, optimum, out
        self.batched = batched  # BatchedDQN: its target and optimizer state go into the agents before a checkpoint
        self.workers = workers  # WorkerCollection: its workers' selector states go into a checkpoint
        grid = env.grid
        self.results = {
            "task": "train", "experiment": cfg.experiment_name, "feeder": grid.spec.name,
            "coupling": grid.spec.coupling, "seed": cfg.seed, "agents": len(agents), "masked": env.masked,
            "single_agent": env.single_agent, "method": optimum["method"], "available_kw": optimum["available_kw"],
            "optimum_weighted": optimum["optimum_weighted"], "optimum_kw": optimum["optimum_kw"],
            "optimum_rated_kw": optimum["optimum_rated_kw"],
            "optimum_pct_of_generation": optimum["optimum_pct_of_generation"],
            "optimum_status": optimum.get("status"), "optimum_upper_bound_weighted": optimum.get("upper_bound_weighted"),
            "optimum_closed_breakers": optimum["closed_breakers"], "status": "running", "episodes": 0,
        }
        self.history: list[dict] = []
        self.violations_train = self.frames = 0
        self.converged_at, self.best = None, None
        self.seconds = dict.fromkeys(("collect", "update", "check", "logging", "checkpoint"), 0.0)
        self.prior_seconds, self.last_checkpoint, self.resumed_from = 0.0, None, None
        self.fingerprint = case_fingerprint(grid)
        self.counts = self._counts()
        self.start_clock()
        self.validation = self._validation_scenarios()
        self.execute = executor(env, LearnedPolicy(agents), cfg.execution)  # as task=evaluate runs it
        self.bar = tqdm(total=cfg.train.episodes, desc=cfg.experiment_name, unit="ep", file=sys.stderr,
                        disable=not (cfg.train.progress and sys.stderr.isatty()), mininterval=1.0)

    def start_clock(self) -> None:
        """train_seconds counts from here (after the tracker's set-up)."""
        self.start = self.tick = self.lap_start = time.perf_counter()

    def lap(self, name: str) -> None:
        """The seconds since the last lap count as ``time/<name>_s``."""
        now = time.perf_counter()
        self.seconds[name] += now - self.lap_start
        self.lap_start = now

    def _counts(self) -> dict[str, int]:
        return {"power_flows": self.env.grid.solve_cache_info().misses, "masks": self.env.mask_cache_info().misses}

    def timing(self) -> dict[str, float]:
        """Cumulative ``time/*``: seconds per part of the loop, OpenDSS solves and masks computed."""
        return {f"time/{k}_s": v for k, v in self.seconds.items()} | {
            f"time/{k}": v - self.counts[k] for k, v in self._counts().items()}

    @property
    def tags(self) -> dict:
        r, cfg = self.results, self.cfg
        return {k: r[k] for k in ("feeder", "coupling", "agents", "masked", "single_agent", "seed", "experiment",
                                  "available_kw", "status")} | {
            "observation": cfg.env.observation, "scenario": cfg.scenario.kind,
            "der_rating": self.env.grid.spec.limits.der_rating, "weights": cfg.feeder.weights,
            "run_dir": str(self.out.resolve())}  # where train.resume=runs:/RUN_ID finds the checkpoints

    def gap(self, weighted: float) -> float:
        best = self.optimum["optimum_weighted"]
        return 1.0 - weighted / best if best else 0.0

    def record(self, episode: int, batch, losses: dict[str, float], per_batch: int = 1) -> dict[str, float]:
        """The episode's metrics (and, every ``eval_every`` episodes, the policy check's); ``per_batch``:
        episodes collected together (workers), frames/s counts all of them from the first one's call."""
        nxt = batch["next"]
        violations = int(nxt["violation"].sum())
        self.violations_train += violations
        self.frames += batch.numel()
        row = {"episode": episode, "return": float(nxt["reward"].sum()),
               "restored_kw": float(nxt["restored_kw"][-1]), "restored_weighted": float(nxt["restored_weighted"][-1]),
               "violations": violations, "epsilon": self.selector.eps,
               "repair_rounds": float(batch["repair_rounds"].float().mean()),
               "frames_per_s": self._frames_per_s(batch.numel() * per_batch, per_batch)}
        metrics = {f"train/{k}": v for k, v in row.items() if k != "episode"} | {
            f"train/loss/{k}": v for k, v in losses.items()}
        if episode % self.cfg.train.eval_every == 0 or episode == self.cfg.train.episodes:
            self.lap("logging")
            check = self.policy_check(episode)
            self.lap("check")
            row.update(check)
            metrics.update({f"check/{k}": v for k, v in check.items()})
        self.history.append(row)
        self.results["episodes"] = episode
        self.bar.update(1)
        self.bar.set_postfix(ret=f"{row['return']:.2f}", restored=f"{row['restored_kw']:.0f} kW",
                             eps=f"{self.selector.eps:.3f}")
        return metrics | self.timing()

    def _frames_per_s(self, frames: int, per_batch: int) -> float:
        self.batch_row = getattr(self, "batch_row", 0) % per_batch
        if self.batch_row == 0:
            self.fps = frames / (time.perf_counter() - self.tick)
            self.tick = time.perf_counter()
        self.batch_row += 1
        return self.fps

    def _validation_scenarios(self) -> list[Scenario] | None:
        """With a scenario distribution, the val split's first scenarios (seeded like training)."""
        if self.env.sampler is None:
            return None
        grid, active = self.env.grid, self.env.grid.scenario
        val = dataclasses.replace(self.env.sampler, split="val")
        scenarios = [draw_scenario(grid, val, i) for i in range(self.cfg.train.validation_scenarios)]
        grid.set_scenario(active)
        return scenarios

    def score(self, value: float, rejected: int) -> tuple[float, float]:
        """A check's rank for keep_best (``train.best_by``): higher is better."""
        if self.cfg.train.best_by == "most_restored":
            return (value, -rejected)
        return (-rejected, value)

    def policy_check(self, episode: int) -> dict[str, float]:
        """The learned decentralized policy without exploration, on cached power flows (the case, or the
        validation scenarios: mean share of each scenario's weighted load restored); keeps the
        best-checked weights. (Not the greedy heuristic baseline: the learned policy acting greedily.)"""
        if self.validation is None:
            check = self.execute(fresh=False)
            value, rejected = check["restored_weighted"], check["rejected"]
            gap = self.gap(value)
            row = {"policy_weighted": value, "policy_rejected": rejected, "policy_gap": gap}
            converged = gap <= self.cfg.train.target_gap and not rejected
        else:
            value, rejected = self.validate()
            row, converged = {"policy_share": value, "policy_rejected": rejected}, False
        if self.converged_at is None and converged:
            self.converged_at = episode
        score = self.score(value, rejected)
        if self.cfg.train.keep_best and (self.best is None or score >= self.best[0]):  # ties: the later policy
            self.best = (score, episode, [copy.deepcopy(a.qnet.state_dict()) for a in self.agents])
        return row

    def validate(self) -> tuple[float, int]:
        """(mean share of weighted load restored, rejected joint actions) over the validation scenarios;
        the env's active scenario is put back."""
        grid, active = self.env.grid, self.env.grid.scenario
        shares, rejected = [], 0
        for scenario in self.validation:
            grid.set_scenario(scenario)
            result = self.execute(fresh=False)
            shares.append(result["restored_weighted"] / grid.total_weighted)
            rejected += result["rejected"]
        grid.set_scenario(active)
        self.env.observer.refresh()
        return float(np.mean(shares)), rejected

    def checkpoint(self, episode: int | None = None) -> Path:
        """A resumable checkpoint of the run as it stands after ``episode`` (default: the last one done)."""
        if self.batched is not None:
            self.batched.sync(full=True)
        episode = self.results["episodes"] if episode is None else episode
        env = self.env
        state = {
            "agents": {a.name: {"agent": a.state_dict(), "qnet": a.qnet.state_dict(), "buffer": a.buffer.state_dict()}
                       for a in self.agents},
            "selector": {"generator": self.selector.generator.get_state(), "eps": self.selector.eps},
            "env": {"episode_index": env.episode_index, "rng": env._rng.get_state()},
            "rng": ckpt.rng_state(),
            **({"workers": self.workers.state()} if self.workers is not None else {}),
            "book": {"history": self.history, "violations_train": self.violations_train, "frames": self.frames,
                     "converged_at": self.converged_at, "seconds": self.seconds,
                     "train_seconds": self.prior_seconds + time.perf_counter() - self.start,
                     "best": None if self.best is None else {"score": list(self.best[0]), "episode": self.best[1],
                                                             "weights": self.best[2]}},
        }
        meta = {"experiment": self.cfg.experiment_name, "seed": self.cfg.seed, "case": self.fingerprint,
                "groups": [a.name for a in self.agents], "mlflow_run_id": self.results.get("mlflow_run_id"),
                "tracking_uri": self.results.get("tracking_uri")}
        self.last_checkpoint = ckpt.write(self.out / "checkpoints", episode, state,
                                          OmegaConf.to_yaml(OmegaConf.structured(self.cfg)), meta)
        return self.last_checkpoint

    def restore(self, path: Path, manifest: dict, state: dict) -> None:
        """Everything of a checkpoint but the global RNG states (:meth:`restore_rng`, just before the loop):
        agents, buffers, selector, the env's episode state, the run's history and counters."""
        where = f"train.resume: {path}"
        if manifest.get("case") != self.fingerprint:
            raise ckpt.CheckpointError(f"{where} was trained on another case (the feeder spec or its files differ "
                                       f"from {self.env.grid.spec.source})")
        if manifest.get("groups") != [a.name for a in self.agents]:
            raise ckpt.CheckpointError(f"{where} holds agents {manifest.get('groups')}, this case has "
                                       f"{[a.name for a in self.agents]}")
        try:
            for agent in self.agents:
                saved = state["agents"][agent.name]
                agent.load_state_dict(saved["agent"])
                agent.qnet.load_state_dict(saved["qnet"])
                agent.buffer.load_state_dict(saved["buffer"])
            self.selector.generator.set_state(state["selector"]["generator"])
            self.selector.eps = float(state["selector"]["eps"])
            env, saved = self.env, state["env"]
            env.episode_index = int(saved["episode_index"])
            env._rng.set_state(saved["rng"])
            if self.batched is not None:
                self.batched.reload()
            book = state["book"]
            self.history, self.violations_train, self.frames = list(book["history"]), int(book["violations_train"]), \
                int(book["frames"])
            self.converged_at, self.seconds = book["converged_at"], dict(book["seconds"])
            self.prior_seconds = float(book["train_seconds"])
            best = book["best"]
            self.best = None if best is None else (tuple(best["score"]), int(best["episode"]), list(best["weights"]))
            self.rng = state["rng"]
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ckpt.CheckpointError(f"{where} does not fit this run ({type(exc).__name__}: "
                                       f"{str(exc).splitlines()[0][:160] if str(exc) else ''})") from None
        self.results["episodes"] = int(manifest["episode"])
        self.resumed_from = {"checkpoint": str(path), "episode": int(manifest["episode"])}
        self.results["resumed_from"] = self.resumed_from
        self.bar.reset(total=self.cfg.train.episodes)
        self.bar.update(int(manifest["episode"]))

    def restore_rng(self) -> None:
        ckpt.set_rng_state(self.rng)

    def finish(self) -> dict:
        """Training done: the resumable checkpoint, the executed policy (the best-checked one when
        ``keep_best``), its decentralized evaluation with fresh OpenDSS solves, and the results."""
        self.bar.close()
        train_seconds = self.prior_seconds + time.perf_counter() - self.start
        self.checkpoint()
        if self.validation is None:
            final = self.execute(fresh=False)
            final_value, rejected = final["restored_weighted"], final["rejected"]
        else:
            final_value, rejected = self.validate()
        final_score = self.score(final_value, rejected)
        selected = self.results["episodes"]
        if self.best is not None and self.best[0] > final_score:
            selected = self.best[1]
            for agent, weights in zip(self.agents, self.best[2]):
                agent.qnet.load_state_dict(weights)
        for agent in self.agents:  # the executed policy: Q-network weights only
            agent.save_policy(self.out / "policy" / f"{agent.name}.pt")
        self.env.grid.set_scenario(Scenario())  # the final evaluation is the spec's case (held-out sets: task=evaluate)
        runs = [self.execute(fresh=True) for _ in range(self.cfg.train.solution_repeats)]  # the same greedy sequence, timed again
        evaluation = runs[0]
        self.results.update({
            "restored_kw": evaluation["restored_kw"], "restored_weighted": evaluation["restored_weighted"],
            "restored_rated_kw": evaluation["restored_rated_kw"],
            "restored_pct_of_generation": evaluation["restored_pct_of_generation"],
            "optimality_gap": self.gap(evaluation["restored_weighted"]), "violations_train": self.violations_train,
            "violations_eval": evaluation["violations"], "rejected_eval": evaluation["rejected"],
            "episodes_to_converge": self.converged_at,
            "selected_episode": selected, "final_policy_value": final_value, "frames": self.frames,
            "train_seconds": train_seconds, "solution_seconds": statistics.median(r["solution_seconds"] for r in runs),
            "closed_breakers": evaluation["closed_breakers"], "sequence": evaluation["sequence"], "status": "complete",
        })
        return self.results

    def fail(self, exc: BaseException, tracker) -> None:
        """An interrupted or failed run: results.json says so, the checkpoints stay."""
        self.results["status"] = "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed"
        self.results["error"] = f"{type(exc).__name__}: {exc}"
        self.results["violations_train"] = self.violations_train
        if self.last_checkpoint is not None:
            self.results["checkpoint"] = str(self.last_checkpoint)
            log.info("checkpoint of episode %d: %s (continue with train.resume=%s)", self.checkpoint_episode,
                     self.last_checkpoint, self.out)
        tracker.set_tags({"status": self.results["status"]} | (  # first: the store agrees even when the disk is full
            {"checkpoint_episode": self.checkpoint_episode} if self.last_checkpoint is not None else {}))
        try:
            write_results(self.results, self.out)
        except OutputError as problem:  # the disk is full: the run's own error (``exc``) is the one error line
            log.warning("%s", problem)
            return
        tracker.artifact(self.out / "results.json")
        if self.cfg.tracking.log_checkpoints and self.last_checkpoint is not None:
            tracker.artifact(self.out / "checkpoints", "checkpoints")

    @property
    def checkpoint_episode(self) -> int | None:
        return None if self.last_checkpoint is None else int(self.last_checkpoint.name.removeprefix(ckpt.PREFIX))

    def save(self, tracker) -> None:
        """results.json, the config, figures and the policy in the run directory and the MLflow run: the
        files at the artifact root, the executed policy as ``policy/<group>.pt`` beside ``config.yaml``
        (what ``policy=runs:/RUN_ID`` reads) and as the run's logged model ``dqn_policy``; ``checkpoints/``
        only with ``tracking.log_checkpoints``; the decentralized result as ``final/*`` metrics."""
        out, grid, results = self.out, self.env.grid, self.results
        title = f"{self.cfg.experiment_name} (seed {self.cfg.seed})"
        OmegaConf.save(OmegaConf.structured(self.cfg), out / "config.yaml")
        write_results(results, out)
        artifacts = [out / "config.yaml", out / "results.json",
                     training_curve(self.history, self.optimum["optimum_weighted"], out / "training_curve.png", title),
                     sequence_csv(results["sequence"], out / "sequence.csv"),
                     sequence_plot(results["sequence"], grid.available_kw, self.optimum["optimum_rated_kw"],
                                   out / "sequence.png", title)]
        for path in artifacts:
            tracker.artifact(path)
        tracker.artifact(out / "policy", "policy")
        if self.cfg.tracking.log_checkpoints:
            tracker.artifact(out / "checkpoints", "checkpoints")
        tracker.log_model([(out / "config.yaml", None), (out / "policy", "policy")])
        tracker.log({f"final/{k}": results[k] for k in FINAL}, step=results["episodes"])
        tracker.set_tags({"status": "complete"})

    def summary(self) -> str:
        r, o = self.results, self.optimum
        return (f"{r['experiment']}: restored {r['restored_weighted']:.1f} weighted | {r['restored_rated_kw']:.1f} kW "
                f"rated ({r['restored_pct_of_generation']:.2f}% of {r['available_kw']:.0f} kW), optimum "
                f"{o['optimum_weighted']:.1f} weighted | {o['optimum_rated_kw']:.1f} kW rated ({o['method']}, "
                f"{o.get('status')}), gap "
                f"{r['optimality_gap']:.4f}, violations train/eval {r['violations_train']}/{r['violations_eval']} "
                f"({r['rejected_eval']} rejected), {r['train_seconds']:.1f} s; run {self.out}, MLflow run "
                f"{r['mlflow_run_id']} in {r['tracking_uri']}")
