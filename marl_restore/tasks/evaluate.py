"""``task=evaluate``: a policy on a held-out scenario set, each scenario beside its own optimum.

    python -m marl_restore task=evaluate feeder=ieee123 scenario=random policy=P \
        scenarios.split=test scenarios.count=100 scenarios.seed=0

``policy``: a training run directory, ``runs:/RUN_ID`` (an MLflow run), ``models:/MODEL_ID`` (its
logged model), ``greedy`` (centralized look-ahead), ``greedy_multi`` (its best of three rankings), ``rollout`` (the base-policy rollout on either, ``rollout.*``), ``greedy_local`` (decentralized), ``greedy_local_clock`` (the same on a shared clock), ``greedy_island_clock`` (that clock with its island's
broadcast budget and reference phasors: not decentralized, the value of sharing them), ``milp`` (the
per-scenario optimum as a switching plan) or ``plans`` (an external method's switching sequences,
``evaluate.plans``). Scenarios come from the command's ``scenario`` distribution (``fixed``: the spec's
one case) and ``scenarios`` set, or with ``evaluate.frozen`` from a task=freeze file with their optima
(:mod:`.frozen`: the file's set replaces both sections, nothing is solved); every policy is executed with a
power-flow check before each action (:mod:`marl_restore.policies.execution`). Per scenario: restored
weighted load, the optimum (cached, with its status and bound; one MILP per run, reused across the
scenarios and warm-started from the greedy: :class:`marl_restore.optimum.ScenarioOptima`), the gap to it (and to the bound),
steps, seconds, violations (executed violating states: 0 by construction) and rejected joint actions. results.json aggregates them;
scenarios.csv and gap_distribution.png sit beside it; the same go to MLflow as an evaluation run, linked
to the training run of a learned policy (:mod:`marl_restore.tracking.evaluation`).
"""

from __future__ import annotations

import logging
import dataclasses
import functools
import statistics
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from ..config import BASELINE_POLICIES, Config
from ..env import RestorationEnv, sampler
from ..errors import ConfigError
from ..grid import RestorationGrid
from ..grid.scenario import Scenario, draw_scenario
from ..optimum import ScenarioOptima, fill_optima
from ..optimum.plan import milp_plan
from ..policies import (GREEDY_PLANS, GreedyLocal, GreedyLocalClock, LearnedPolicy, execute, execute_plan, greedy_plan,
                        rollout_plan)
from ..policies.budget import LocalBudget
from ..policies.recipe import executor, resolved
from ..policies.phase import phase_screened
from ..policies.load import load_weights
from ..results import run_dir
from ..tracking import check_store, store_calls, tracking_uri
from ..tracking.runs import fetch_run
from .frozen import read_frozen, read_plans
from .partial import PartialResults, write_csv
from ..tracking.evaluation import log_evaluation

log = logging.getLogger(__name__)

BASELINES = BASELINE_POLICIES


def make_policy(cfg: Config, grid: RestorationGrid, names: list[str] | None = None):
    """(name, run function, the trained run's id or None, the execution recipe or None, the trained run's
    ``env`` settings or None): ``run()`` restores the grid's active scenario. ``names``: the
    scenarios ``policy=plans`` must hold a sequence for (a frozen set's)."""
    source = cfg.policy
    if source == "plans":  # each state checked before it is switched to, as a centralized plan
        plans = read_plans(cfg.evaluate.plans, grid.breaker_names, names)
        return source, lambda: execute_plan(grid, plans[grid.scenario.name]), None, None, None
    if source in GREEDY_PLANS or source == "rollout":
        plan = GREEDY_PLANS.get(source) or functools.partial(rollout_plan, **dataclasses.asdict(cfg.rollout))
        return source, lambda: (lambda p: {**execute_plan(grid, p["sequence"], decision_seconds=p["seconds"]),
                                           "power_flows": p["power_flows"]})(plan(grid)), None, None, None
    if source == "milp":
        return source, lambda: milp_plan(cfg, grid), None, None, None
    env_cfg = cfg.env
    if source == "greedy_local":
        env = RestorationEnv(grid, dataclasses.replace(env_cfg, observation="local", communication="none"))
        return source, lambda: execute(env, GreedyLocal(env)), None, None, None
    if source in ("greedy_local_clock", "greedy_island_clock"):  # the clock, then a completion; phase screens with per-phase limits
        env = RestorationEnv(grid, dataclasses.replace(env_cfg, observation="local", communication="none"))
        per_phase = grid.spec.limits.der_rating == "per_phase"
        if source == "greedy_local_clock":  # own measurements: the own-phase screen, the priority completion
            clock = phase_screened(env, GreedyLocalClock(env), per_phase)
            fill = phase_screened(env, LocalBudget(env, GreedyLocal(env), priority=True), per_phase)
        else:  # both behind the island's broadcast budget and reference phasors
            clock, fill = (phase_screened(env, LocalBudget(env, rule, island=True), per_phase, island=True)
                           for rule in (GreedyLocalClock(env), GreedyLocal(env)))
        return source, lambda: execute(env, clock, fill=fill, turns=True), None, None, None
    if not source:
        raise ConfigError(f"policy: give a run directory, runs:/RUN_ID, models:/MODEL_ID or one of {list(BASELINES)}")
    with store_calls(cfg.tracking.timeout):
        if source.startswith(("runs:/", "models:/")):
            check_store(cfg)
        fetched = fetch_run(source, tracking_uri(cfg))
    trained = fetched.config
    if trained.feeder.spec != cfg.feeder.spec:
        raise ConfigError(f"policy: {source} was trained on {trained.feeder.spec}, not {cfg.feeder.spec}")
    from ..agents import make_agents

    env = RestorationEnv(grid, trained.env)
    agents = make_agents(env, trained.agent)
    load_weights(agents, fetched.weights, source)
    run_id = fetched.run_id
    recipe = resolved(cfg.execution, trained.execution)  # the run's own, but for the keys the command line sets
    if recipe.fill != "none" and env.observer.kind != "local":
        raise ConfigError(f"execution.fill: {recipe.fill} reads the local observation; {source} was trained with "
                          f"env.observation={trained.env.observation}")
    return "learned", executor(env, LearnedPolicy(agents), recipe), run_id, recipe, trained.env


def scenario_list(cfg: Config, grid: RestorationGrid) -> list[int | None]:
    if sampler(cfg, cfg.scenarios.split, cfg.scenarios.seed) is None:
        return [None]  # scenario=fixed: the spec's one case
    return list(range(cfg.scenarios.count))


def held_out(cfg: Config, grid: RestorationGrid) -> tuple[list[int | None], Callable[[int | None], Scenario],
                                                          ScenarioOptima]:
    """The config's scenario set as every evaluation (and task=freeze) gets it: the indices, scenario
    ``index`` drawn (leaving the grid on it; None: the spec's fixed case) and their optima (one MILP for
    the run, reused across its scenarios and warm-started from the greedy, the cache as ever; with
    ``optimum.workers`` > 1 solved first in worker processes, into the cache the calls then read)."""
    draws = sampler(cfg, cfg.scenarios.split, cfg.scenarios.seed)
    optima = ScenarioOptima.from_config(grid, cfg, warm_start=lambda g: greedy_plan(g)["state"])
    indices = scenario_list(cfg, grid)
    if cfg.optimum.workers > 1:
        fill_optima(cfg, indices)
    return indices, lambda index: Scenario() if index is None else draw_scenario(grid, draws, index), optima


def evaluate_task(cfg: Config) -> dict:
    torch.set_num_threads(cfg.train.torch_threads)  # as in training: tiny networks, no thread spin under load
    grid = RestorationGrid.from_config(cfg)
    frozen = read_frozen(cfg.evaluate.frozen, grid, cfg) if cfg.evaluate.frozen else None
    cfg = frozen.cfg if frozen else cfg  # a frozen file's scenario set replaces the command's
    name, run, trained_run, recipe, trained_env = make_policy(cfg, grid, frozen and frozen.names)
    indices, scenario_at, optima = held_out(cfg, grid)  # a frozen set is the sampler's (read_frozen checks)
    if frozen:  # its claimed optima checked against this run's own
        solve, optima = optima, lambda: frozen.confirmed(solve())
    out = run_dir()
    partial = PartialResults(cfg, out, len(indices))
    header = {"task": "evaluate", "feeder": grid.spec.name, "policy": cfg.policy, "policy_kind": name}
    with partial.stop_on_signals():
        for position, index in enumerate(indices):
            scenario = scenario_at(index)
            if not partial.done(position, scenario.name):
                partial.add(scenario_row(grid, scenario, optima, run), header)
    rows = partial.rows
    grid.set_scenario(Scenario())
    write_csv(rows, out / "scenarios.csv")
    summary = aggregate(rows)
    gap_figure(rows, name, out / "gap_distribution.png")
    log.info(f"{name} on {len(rows)} {cfg.scenarios.split} scenario(s) of {grid.spec.name}: mean gap "
             f"{summary['mean_gap']:.4f} (p95 {summary['p95_gap']:.4f}, worst {summary['worst_gap']:.4f}), "
             f"{summary['within_1pct']:.0%} within 1 %, {summary['violations']} violations, "
             f"{summary['rejected']} rejected ({summary['rejected_share']:.1%} of steps)")
    results = {"task": "evaluate", "feeder": grid.spec.name, "policy": cfg.policy, "policy_kind": name,
               "execution": None if recipe is None else dataclasses.asdict(recipe),
               "communication": None if trained_env is None else trained_env.communication,
               "env": None if trained_env is None else dataclasses.asdict(trained_env),  # what the learned policy ran on
               "trained_run_id": trained_run, "scenario_kind": cfg.scenario.kind, "split": cfg.scenarios.split,
               "seed": cfg.scenarios.seed, "frozen": cfg.evaluate.frozen, "plans": cfg.evaluate.plans, **summary,
               "per_scenario": rows, "resume_key": partial.key, "resumed_rows": partial.kept, "status": "complete"}
    results.update(log_evaluation(cfg, results, out, grid.spec.name))
    return results


def scenario_row(grid: RestorationGrid, scenario: Scenario, optima: ScenarioOptima, run) -> dict:
    """One scenario: its optimum (cached or solved), then the policy's restoration, side by side."""
    grid.set_scenario(scenario)
    optimum = optima()
    grid.set_scenario(scenario)
    result = run()
    best, bound = optimum["optimum_weighted"], optimum["upper_bound_weighted"]
    return {"scenario": scenario.name, "restored_weighted": result["restored_weighted"],
            "restored_rated_kw": result["restored_rated_kw"], "optimum_weighted": best,
            "optimum_status": optimum.get("status", "optimal"), "upper_bound_weighted": bound,
            "gap": 1 - result["restored_weighted"] / best if best else 0.0,
            "gap_to_bound": 1 - result["restored_weighted"] / bound if bound else 0.0,
            "steps": result["steps"], "violations": result["violations"], "rejected": result["rejected"],
            "solution_seconds": result["solution_seconds"], "decision_seconds": result["decision_seconds"],
            "power_flows": result.get("power_flows"),  # a centralized plan's solves (cache misses)
            "optimum_seconds": optimum.get("seconds", 0.0), "optimum_cached": optimum.get("cached", False)}


def aggregate(rows: list[dict]) -> dict:
    gaps = np.array([r["gap"] for r in rows])
    steps = sum(r["steps"] for r in rows)
    return {"scenarios": len(rows), "mean_gap": float(gaps.mean()), "median_gap": float(np.median(gaps)),
            "p95_gap": float(np.percentile(gaps, 95)), "worst_gap": float(gaps.max()),
            "within_1pct": float((gaps <= 0.01).mean()), "violations": sum(r["violations"] for r in rows),
            "rejected": sum(r["rejected"] for r in rows),
            "rejected_share": sum(r["rejected"] for r in rows) / steps if steps else 0.0,
            "solution_seconds_mean": statistics.mean(r["solution_seconds"] for r in rows),
            "decision_seconds_mean": statistics.mean(r["decision_seconds"] for r in rows),
            "optimum_seconds_mean": statistics.mean(r["optimum_seconds"] for r in rows)}


def gap_figure(rows: list[dict], name: str, path: Path) -> Path:
    from ..viz.figures import gap_distribution

    return gap_distribution({name: [r["gap"] for r in rows]}, path)
