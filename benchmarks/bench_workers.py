"""Profile of worker collection (train.py's loop at episode 0's epsilon, as task=benchmark's workers lever):
paired runs of 1 worker, 2 workers and 2 workers with collector.overlap. Per run: frames/s, the main
process's wall seconds waiting for batches, learning and pushing weights, its CPU seconds; per worker the
wall and CPU seconds of its env steps and of its selector (the joint repair's power flows), its power
flows solved and its CPU seconds in all.

    python benchmarks/bench_workers.py EXPERIMENT EPISODES REPEATS [overrides...]
    python benchmarks/bench_workers.py ieee8500_masked 6 2
"""

from __future__ import annotations

import functools
import json
import os
import sys
import tempfile
import time

import torch

from marl_restore.config import compose
from marl_restore.env import make_env
from marl_restore.loops import collection
from marl_restore.loops.learner import learn_from, make_learner, seed_everything


def timed(figures: dict, wall: str, cpu: str, call):
    """``call`` adding its wall and CPU seconds to ``figures``."""
    def run(*args):
        start, start_cpu = time.perf_counter(), time.process_time()
        out = call(*args)
        figures[wall] += time.perf_counter() - start
        figures[cpu] += time.process_time() - start_cpu
        return out
    return run


def timed_worker_env(cfg, index, workers, *args, out: str):
    """A worker's env whose step and selector are timed; its figures written to ``out``.index per episode."""
    env = collection.worker_env(cfg, index, workers, *args)
    base, selector = env.base_env, env.transform.selector
    figures = dict.fromkeys(("env_step", "env_cpu", "select", "select_cpu"), 0.0)
    start, start_cpu, steps = time.perf_counter(), time.process_time(), [0]
    step = timed(figures, "env_step", "env_cpu", base._step)

    def counted(td):
        result = step(td)
        steps[0] += 1
        if steps[0] % base.horizon == 0:
            figures.update(steps=steps[0], solves=base.grid.solve_cache_info().misses,
                           cpu=time.process_time() - start_cpu, wall=time.perf_counter() - start)
            with open(f"{out}.{index}", "w") as handle:
                json.dump(figures, handle)
        return result

    base._step, selector.forward = counted, timed(figures, "select", "select_cpu", selector.forward)
    return env


def run(overrides: list[str], workers: int, overlap: bool, episodes: int, out: str) -> dict:
    cfg = compose(overrides + [f"collector.workers={workers}", f"collector.overlap={str(overlap).lower()}"])
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.train.torch_threads)
    env = make_env(cfg)
    plain, collection.worker_env = collection.worker_env, functools.partial(timed_worker_env, out=out)
    start = time.perf_counter()
    agents, _, collector, batched = make_learner(env, cfg, episodes)
    collection.worker_env = plain
    row = {"workers": workers, "overlap": overlap, "startup": time.perf_counter() - start, "frames": 0, "learn_cpu": 0.0}
    wait = learn = push = 0.0
    start = tick = time.perf_counter()
    start_cpu = time.process_time()
    for batch in collector:
        arrived = time.perf_counter()
        wait += arrived - tick
        cpu = time.process_time()
        learn_from(batch, agents, cfg.train, env.penalty, batched)
        row["learn_cpu"] += time.process_time() - cpu
        learned = time.perf_counter()
        learn += learned - arrived
        row["frames"] += batch.numel()
        if workers > 1:
            collector.push()  # deferred while a batch is in flight (overlap)
        tick = time.perf_counter()
        push += tick - learned
    seconds = time.perf_counter() - start
    row.update(seconds=seconds, frames_per_s=row["frames"] / seconds, wait=wait, learn=learn, push=push,
               main_cpu=time.process_time() - start_cpu, main_solves=env.grid.solve_cache_info().misses)
    collector.shutdown()
    if workers > 1:
        row["per_worker"] = [json.load(open(f"{out}.{k}")) for k in range(workers)]
    return row


if __name__ == "__main__":
    experiment, episodes, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    out = os.path.join(tempfile.gettempdir(), f"bench_workers_{os.getpid()}")
    for _ in range(repeats):
        for workers, overlap in ((1, False), (2, False), (2, True)):
            print(json.dumps(run([f"+experiment={experiment}", *sys.argv[4:]], workers, overlap, episodes, out)),
                  flush=True)
