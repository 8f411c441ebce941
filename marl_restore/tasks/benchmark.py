"""``task=benchmark``: the configured set-up ("fast") against a naive one, same seed, one process.

- fast: ``cfg`` as given: the power-flow cache (``feeder.cache_size``), the grid's exact power-budget
  screen, ``env.mask_check`` as configured.
- naive: no cache (``cache_size=0``: every lookup solves), no budget screen, ``mask_check=power_flow``
  (one OpenDSS solve per candidate flip for every mask).

Figures per configuration: env steps/s with a cold and a warm cache (seeded random play, replayed),
training frames/s (train.py's loop, fully random epsilon), the decentralized solution's seconds
(every step solved fresh), and once the MILP optimum's seconds against exact enumeration on the
naive grid when the feeder is small enough. The per-scenario optimum lever: ``benchmark.optimum_scenarios``
test-split scenarios of the random distribution, each solved by a fresh cold MILP (build and solve,
as ``solve_optimum``) and by the reused, greedy-warm-started one (``ScenarioOptima``), no result
cache. ``speedup`` says how many times faster fast is:
fast / naive for rates, naive / fast for seconds. ``max_seconds`` caps each measurement.
"""

from __future__ import annotations

import json
import logging
import dataclasses
import os
import statistics
import time

import torch
from torchrl.envs.utils import step_mdp

from ..env import make_env
from ..grid import RestorationGrid
from ..config import BenchmarkConfig, Config
from ..optimum import ScenarioOptima, solve_optimum
from ..config import ScenarioConfig, group_defaults
from ..env import sampler
from ..grid.scenario import draw_scenario
from ..policies import greedy_plan
from ..policies import LearnedPolicy, execute
from ..agents.batched import BatchedDQN
from ..loops.collection import WorkerCollection
from ..loops.learner import learn_from, make_learner, seed_everything

log = logging.getLogger(__name__)

def configurations(cfg: Config) -> list[tuple[str, Config, dict]]:
    """(name, config, extra RestorationGrid keywords) of the two set-ups."""
    naive = dataclasses.replace(cfg, feeder=dataclasses.replace(cfg.feeder, cache_size=0),
                                env=dataclasses.replace(cfg.env, mask_check="power_flow"))
    return [("fast", cfg, {"budget_screen": True}), ("naive", naive, {"budget_screen": False})]


def solves(env) -> int:
    """Power flows through the grid's cache since its last clear (with cache_size=0: every call)."""
    return env.grid.solve_cache_info().misses


def env_steps(env, steps: int, seed: int, max_seconds: float) -> dict:
    """Seeded random play (``rand_action`` over the masks), reset at done, stopped after max_seconds."""
    before = solves(env)
    start = time.perf_counter()
    env.set_seed(seed)
    td, done = env.reset(), 0
    while done < steps and time.perf_counter() - start < max_seconds:
        td = env.step(env.rand_action(td))
        done += 1
        td = env.reset() if td["next", "done"].item() else step_mdp(td)
    seconds = time.perf_counter() - start
    return {"steps": done, "seconds": seconds, "steps_per_s": done / seconds, "solves": solves(env) - before}


def training(env, cfg: Config, episodes: int, max_seconds: float):
    """train.py's loop from a cold cache, epsilon held at episode 0's value; stops after the episode
    that passes max_seconds. Returns the agents and the figures."""
    seed_everything(cfg.seed)
    env.cache_clear()
    agents, _, collector, batched = make_learner(env, cfg, episodes)
    frames = done = updates = 0
    before, start = solves(env), time.perf_counter()
    for batch in collector:
        losses = learn_from(batch, agents, cfg.train, env.penalty, batched)
        frames, done = frames + batch.numel(), done + 1
        updates += cfg.train.updates_per_episode if losses else 0
        if time.perf_counter() - start > max_seconds:
            break
    seconds = time.perf_counter() - start
    collector.shutdown()
    return agents, {"episodes": done, "frames": frames, "updates_per_agent": updates, "seconds": seconds,
                    "frames_per_s": frames / seconds, "solves": solves(env) - before}


def solution(env, agents, repeats: int) -> dict:
    """Median seconds of the decentralized solution (every step solved fresh in OpenDSS), its steps
    and restored weighted load (the same in every repetition: the policy is greedy)."""
    runs = [execute(env, LearnedPolicy(agents), fresh=True) for _ in range(repeats)]
    return {"solution_seconds": statistics.median(r["solution_seconds"] for r in runs),
            "solution_steps": len(runs[0]["sequence"]), "solution_restored_weighted": runs[0]["restored_weighted"]}


def optimum_figures(fast_grid, naive_grid, cfg: Config) -> dict:
    """The MILP (as optimum_from_config runs it, no result cache) and, when the feeder is small
    enough, exact enumeration on the naive grid."""
    opt = cfg.optimum
    start = time.perf_counter()
    milp = solve_optimum(fast_grid, opt.max_enumeration_states, False, "milp", dataclasses.asdict(opt.milp))
    out = {"milp_seconds": time.perf_counter() - start, "milp_solve_seconds": milp["milp_solve_seconds"],
           "milp_rounds": milp["milp_rounds"], "milp_optimum_weighted": milp["optimum_weighted"],
           "enumeration_seconds": None, "enumeration_optimum_weighted": None}
    if 2 ** len(naive_grid.breaker_names) <= opt.max_enumeration_states:
        start = time.perf_counter()
        found = solve_optimum(naive_grid, opt.max_enumeration_states, False, "enumeration")
        out.update(enumeration_seconds=time.perf_counter() - start,
                   enumeration_optimum_weighted=found["optimum_weighted"])
    return out


def random_scenarios(cfg: Config) -> Config:
    """``cfg`` with the random scenario distribution: its own when random, else conf/scenario/random.yaml."""
    if cfg.scenario.kind == "random":
        return cfg
    return dataclasses.replace(cfg, scenario=group_defaults(ScenarioConfig, "scenario/random.yaml"))


def milp_reuse_figures(grid: RestorationGrid, cfg: Config, count: int) -> dict:
    """Per scenario (``count`` of the random distribution's test split): seconds of a fresh cold MILP
    (network and models built, no start) and of the reused, greedy-warm-started one, alternating, no
    result cache; statuses and optima of both (a proof allows them to differ within the gap)."""
    opt, draws = cfg.optimum, sampler(random_scenarios(cfg), "test", cfg.scenarios.seed)
    milp = dataclasses.asdict(opt.milp)
    reused = ScenarioOptima(grid, opt.max_enumeration_states, False, "milp", milp,
                            warm_start=lambda g: greedy_plan(g)["state"])
    rows = []
    for index in range(count):
        scenario = draw_scenario(grid, draws, index)
        row = {"scenario": scenario.name}
        for name, run in (("fresh", lambda: solve_optimum(grid, opt.max_enumeration_states, False, "milp", milp)),
                          ("reused", reused)):
            grid.set_scenario(scenario)
            start = time.perf_counter()
            found = run()
            row[name] = {"seconds": time.perf_counter() - start, "status": found["status"],
                         "optimum_weighted": found["optimum_weighted"],
                         "upper_bound_weighted": found["upper_bound_weighted"], "rounds": found["milp_rounds"],
                         "milp_build_seconds": found["milp_build_seconds"],
                         "milp_solve_seconds": found["milp_solve_seconds"], "verify_seconds": found["verify_seconds"]}
        rows.append(row)
        log.info(f"benchmark: optimum {scenario.name}: fresh {row['fresh']['seconds']:.2f} s "
                 f"({row['fresh']['status']}), reused {row['reused']['seconds']:.2f} s ({row['reused']['status']})")
    grid.set_scenario(type(scenario)())
    fresh, reused_s = ([r[k]["seconds"] for r in rows] for k in ("fresh", "reused"))
    return {"scenarios": count, "split": "test", "seed": cfg.scenarios.seed, "time_limit": opt.milp.time_limit,
            "fresh_seconds": spread(fresh), "reused_seconds": spread(reused_s),
            "same_status": sum(r["fresh"]["status"] == r["reused"]["status"] for r in rows),
            "same_optimum": sum(abs(r["fresh"]["optimum_weighted"] - r["reused"]["optimum_weighted"]) <= 1e-6
                                for r in rows),
            "optimal": {k: sum(r[k]["status"] == "optimal" for r in rows) for k in ("fresh", "reused")},
            "per_scenario": rows}


def spread(values: list[float]) -> dict:
    """Median, min and max of repeated measurements."""
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "runs": values}


def update_seconds(agents, cfg: Config, episodes: int, repeats: int) -> dict:
    """Gradient-step seconds per training episode (``updates_per_episode`` steps of every agent) from
    the agents' filled buffers: each agent's DQNLoss after another against the batched agents
    (``agent.batched``), ``repeats`` times each, alternating."""
    steps = max(1, cfg.train.updates_per_episode) * episodes
    per_agent, batched = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps):
            for agent in agents:
                agent.update()
        per_agent.append((time.perf_counter() - start) / episodes)
        learner = BatchedDQN(agents, cfg.agent)
        start = time.perf_counter()
        for _ in range(steps):
            learner.update()
        learner.sync()
        batched.append((time.perf_counter() - start) / episodes)
    return {"agents": len(agents), "episodes": episodes, "steps_per_episode": steps // episodes,
            "batch_size": cfg.agent.batch_size, "per_agent_seconds_per_episode": spread(per_agent),
            "batched_seconds_per_episode": spread(batched)}


def worker_training(cfg: Config, workers: int, episodes: int) -> dict:
    """train.py's loop (epsilon held at episode 0's) with ``workers`` env copies (1: in-process), each a
    fresh env (cold caches); the collector's start-up (spawning workers) is timed apart."""
    cfg = dataclasses.replace(cfg, collector=dataclasses.replace(cfg.collector, backend="local", workers=workers))
    seed_everything(cfg.seed)
    env = make_env(cfg)
    start = time.perf_counter()
    agents, _, collector, batched = make_learner(env, cfg, episodes)
    startup = time.perf_counter() - start
    frames = 0
    collect = 0.0
    start = tick = time.perf_counter()
    for batch in collector:
        collect += time.perf_counter() - tick
        learn_from(batch, agents, cfg.train, env.penalty, batched)
        frames += batch.numel()
        if isinstance(collector, WorkerCollection):
            collector.push()
        tick = time.perf_counter()
    seconds = time.perf_counter() - start
    collector.shutdown()
    return {"workers": workers, "frames": frames, "seconds": seconds, "startup_seconds": startup,
            "frames_per_s": frames / seconds, "env_steps_per_s": frames / collect}


def worker_figures(cfg: Config, episodes: int, repeats: int) -> dict:
    """1 against 2 workers, ``repeats`` times each (alternating): training frames/s, env steps/s
    (frames over the seconds spent waiting for batches) and the scaling efficiency."""
    runs = {1: [], 2: []}
    for _ in range(repeats):
        for w in runs:
            runs[w].append(worker_training(cfg, w, episodes))
    out = {}
    for w, rows in runs.items():
        out[f"workers_{w}"] = {k: spread([r[k] for r in rows]) for k in
                               ("frames_per_s", "env_steps_per_s", "startup_seconds", "seconds")}
        out[f"workers_{w}"]["frames"] = rows[0]["frames"]
    one, two = out["workers_1"], out["workers_2"]
    out["speedup"] = two["frames_per_s"]["median"] / one["frames_per_s"]["median"]
    out["env_steps_speedup"] = two["env_steps_per_s"]["median"] / one["env_steps_per_s"]["median"]
    out["scaling_efficiency"] = out["speedup"] / 2
    return out


def measure(cfg: Config, grid_kwargs: dict, bcfg: BenchmarkConfig):
    start = time.perf_counter()
    env = make_env(cfg, RestorationGrid.from_config(cfg, **grid_kwargs))
    row = {"mask_check": env.mask_check, "cache_size": cfg.feeder.cache_size,
           "budget_screen": env.grid.budget_screen, "build_seconds": time.perf_counter() - start}
    env.cache_clear()
    row["env_cold"] = env_steps(env, bcfg.env_steps, cfg.seed, bcfg.max_seconds)
    row["env_warm"] = env_steps(env, row["env_cold"]["steps"], cfg.seed, bcfg.max_seconds)  # same actions
    agents, row["train"] = training(env, cfg, bcfg.train_episodes, bcfg.max_seconds)
    env.trained = agents  # the fast set-up's agents, their buffers filled: the update lever's input
    row.update(solution(env, agents, bcfg.repeats))
    row["solves"] = row["env_cold"]["solves"] + row["env_warm"]["solves"] + row["train"]["solves"]
    return env, row


def ratio(a, b):
    return a / b if a is not None and b else None


def print_table(results: dict) -> None:
    fast, naive = results["configurations"]["fast"], results["configurations"]["naive"]
    opt, up = results["optimum"], results["speedup"]

    def line(label, f, n, s="", fmt=""):  # s: the speed-up (None: not measured), "" on detail rows
        cell = lambda v, spec=fmt: "n/a" if v is None else format(v, spec)  # noqa: E731
        speedup = s if s == "" else cell(s, ".2f") + "x" * (s is not None)
        log.info(f"{label:<34}{cell(f):>14}{cell(n):>14}{speedup:>10}")

    log.info(f"\nbenchmark {results['feeder']} ({results['experiment_name']}, seed {results['seed']}): "
             f"{results['n_breakers']} breakers, {results['agents']} agents, {results['cpu_count']} CPUs, "
             f"torch threads {results['torch_threads']}; mask_check fast={fast['mask_check']} "
             f"naive={naive['mask_check']}")
    log.info(f"{'':<34}{'fast':>14}{'naive':>14}{'speed-up':>10}")
    for key, label in (("env_cold", "env steps/s, cold cache"), ("env_warm", "env steps/s, warm cache")):
        line(label, fast[key]["steps_per_s"], naive[key]["steps_per_s"], up[f"{key}_steps_per_s"], ".1f")
        line("  steps done / solves", f"{fast[key]['steps']}/{fast[key]['solves']}",
             f"{naive[key]['steps']}/{naive[key]['solves']}")
    line("training frames/s", fast["train"]["frames_per_s"], naive["train"]["frames_per_s"],
         up["train_frames_per_s"], ".1f")
    line("  episodes / seconds / solves", *(f"{t['episodes']}/{t['seconds']:.1f}/{t['solves']}"
                                           for t in (fast["train"], naive["train"])))
    line(f"solution s (median of {results['repeats']})", fast["solution_seconds"], naive["solution_seconds"],
         up["solution_seconds"], ".4f")
    line("  steps / restored weighted", *(f"{r['solution_steps']}/{r['solution_restored_weighted']:.1f}"
                                         for r in (fast, naive)))
    line("optimum s: MILP / enumeration", opt["milp_seconds"], opt["enumeration_seconds"], up["optimum_seconds"], ".2f")
    log.info(f"  MILP solve {opt['milp_solve_seconds']:.2f} s in {opt['milp_rounds']} round(s)")
    upd, wk = results["levers"]["batched_update"], results["levers"]["workers"]
    med = lambda d: f"{d['median']:.4g} [{d['min']:.4g}, {d['max']:.4g}]"  # noqa: E731
    log.info(f"update s/episode ({upd['agents']} agents): per agent {med(upd['per_agent_seconds_per_episode'])}, "
             f"batched {med(upd['batched_seconds_per_episode'])}: {results['batched_update_speedup']:.2f}x")
    for w in (1, 2):
        log.info(f"{w} worker(s): training frames/s {med(wk[f'workers_{w}']['frames_per_s'])}, env steps/s "
                 f"{med(wk[f'workers_{w}']['env_steps_per_s'])}, start-up s {med(wk[f'workers_{w}']['startup_seconds'])}")
    log.info(f"workers_speedup {wk['speedup']:.2f}x (scaling efficiency {wk['scaling_efficiency']:.2f})")
    mr = results["levers"]["milp_reuse"]
    log.info(f"per-scenario optimum s ({mr['scenarios']} test scenarios): fresh cold {med(mr['fresh_seconds'])}, "
             f"reused + warm start {med(mr['reused_seconds'])}: milp_reuse_speedup {results['milp_reuse_speedup']:.2f}x; "
             f"optimal {mr['optimal']['fresh']}/{mr['optimal']['reused']}, same optimum {mr['same_optimum']}")


def benchmark_task(cfg: Config) -> dict:
    bcfg = cfg.benchmark
    torch.set_num_threads(cfg.train.torch_threads)
    envs, rows = {}, {}
    for name, config, grid_kwargs in configurations(cfg):
        log.info(f"benchmark: measuring {name} ...")
        envs[name], rows[name] = measure(config, grid_kwargs, bcfg)
    fast, naive = rows["fast"], rows["naive"]
    log.info("benchmark: batched against per-agent updates ...")
    levers = {"batched_update": update_seconds(envs["fast"].trained, cfg, bcfg.train_episodes, bcfg.lever_repeats)}
    log.info("benchmark: 1 against 2 worker processes ...")
    levers["workers"] = worker_figures(cfg, bcfg.train_episodes, bcfg.lever_repeats)
    log.info(f"benchmark: levers {json.dumps(levers)}")  # kept in the job log should a later stage fail
    opt = optimum_figures(envs["fast"].grid, envs["naive"].grid, cfg)
    log.info(f"benchmark: per-scenario optima on {bcfg.optimum_scenarios} scenario(s), fresh against reused ...")
    levers["milp_reuse"] = milp_reuse_figures(envs["fast"].grid, cfg, bcfg.optimum_scenarios)
    results = {
        "task": "benchmark", "feeder": envs["fast"].grid.spec.name, "experiment_name": cfg.experiment_name,
        "seed": cfg.seed, "n_breakers": len(envs["fast"].grid.breaker_names), "agents": len(envs["fast"].group_names),
        "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "repeats": bcfg.repeats,
        "max_seconds": bcfg.max_seconds, "configurations": rows, "optimum": opt, "levers": levers,
        # the lever ratios (medians over benchmark.lever_repeats runs; spreads under levers)
        "batched_update_speedup": ratio(levers["batched_update"]["per_agent_seconds_per_episode"]["median"],
                                        levers["batched_update"]["batched_seconds_per_episode"]["median"]),
        "workers_speedup": levers["workers"]["speedup"],
        "milp_reuse_speedup": ratio(levers["milp_reuse"]["fresh_seconds"]["median"],
                                    levers["milp_reuse"]["reused_seconds"]["median"]),
        "optimum_seconds_median": levers["milp_reuse"]["reused_seconds"]["median"],
        "speedup": {  # how many times faster fast is
            "env_cold_steps_per_s": ratio(fast["env_cold"]["steps_per_s"], naive["env_cold"]["steps_per_s"]),
            "env_warm_steps_per_s": ratio(fast["env_warm"]["steps_per_s"], naive["env_warm"]["steps_per_s"]),
            "train_frames_per_s": ratio(fast["train"]["frames_per_s"], naive["train"]["frames_per_s"]),
            "solution_seconds": ratio(naive["solution_seconds"], fast["solution_seconds"]),
            "optimum_seconds": ratio(opt["enumeration_seconds"], opt["milp_seconds"]),
        },
        "status": "complete",
    }
    print_table(results)
    return results
