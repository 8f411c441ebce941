"""Env steps/s with action masks, cold and warm power-flow cache, per bundled feeder spec.

    python benchmarks/bench_env.py                        # ieee13, ieee123, ieee8500 (missing specs skipped)
    python benchmarks/bench_env.py --feeders ieee13 --steps 5000 --single-agent

Random masked play (``env.rand_action`` samples each group's valid actions) from the post-outage
state, auto-reset every ``--horizon`` steps, through ``EnvBase.step_and_maybe_reset`` as a
collector does. Cold: the grid and mask caches start empty. Warm: the same seeded trajectory
replayed, so every power flow and mask is a cache hit (what is left is TorchRL and the env's
Python). Also times the joint-validity oracle on cached states.
"""

from __future__ import annotations

import argparse
import time

import torch

from marl_restore.env import RestorationEnv
from marl_restore.grid.spec import spec_path


FIRST = 100  # steps of the cold run reported on their own (few states repeat yet)


def run(env: RestorationEnv, steps: int, seed: int, max_seconds: float) -> tuple[int, float, float, int]:
    """Random masked steps; returns (steps done, seconds, seconds for the first FIRST steps, violations)."""
    env.set_seed(seed)
    td = env.reset()
    violations = 0
    start = time.perf_counter()
    first = float("nan")
    for done in range(1, steps + 1):
        td = env.rand_action(td)
        step, td = env.step_and_maybe_reset(td)
        violations += int(step["next", "violation"].item())
        elapsed = time.perf_counter() - start
        if done == FIRST:
            first = elapsed
        if elapsed > max_seconds:
            break
    return done, time.perf_counter() - start, first, violations


def oracle_us(env: RestorationEnv, calls: int = 2000) -> float:
    """Warm ``is_joint_valid`` on the current state's masked joint actions."""
    td = env.reset()
    joints = [env.rand_action(td.clone()) for _ in range(50)]
    for j in joints:
        env.is_joint_valid(j)
    start = time.perf_counter()
    for i in range(calls):
        env.is_joint_valid(joints[i % len(joints)])
    return (time.perf_counter() - start) / calls * 1e6


def bench(name: str, args) -> None:
    t0 = time.perf_counter()
    env = RestorationEnv(name, horizon=args.horizon, masked=True, single_agent=args.single_agent, seed=args.seed)
    build_s = time.perf_counter() - t0
    grid = env.grid
    sizes = ", ".join(f"{g}:{len(b)}" for g, b in env.group_breakers.items())
    print(f"\n{name}: {len(grid.breaker_names)} breakers, groups {sizes}; env built in {build_s:.2f} s")

    env.cache_clear()
    steps, cold_s, first_s, violations = run(env, args.steps, args.seed, args.max_seconds)
    solves = grid.cache_info().misses
    print(f"  cold: {steps / cold_s:9.1f} steps/s  ({steps} steps in {cold_s:.2f} s, {solves} power flows solved, "
          f"{violations} jointly invalid actions rolled back)")
    if steps >= FIRST:
        print(f"        {FIRST / first_s:9.1f} steps/s over the first {FIRST} steps")

    before = grid.cache_info()
    _, warm_s, _, _ = run(env, steps, args.seed, float("inf"))
    new = grid.cache_info().misses - before.misses
    print(f"  warm: {steps / warm_s:9.1f} steps/s  ({steps} steps in {warm_s:.2f} s, {new} new power flows)")
    print(f"  is_joint_valid (warm): {oracle_us(env):.1f} us/call")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--feeders", nargs="+", default=["ieee13", "ieee123", "ieee8500"],
                        help="bundled spec names or YAML paths; missing ones are skipped")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--horizon", type=int, default=10)
    parser.add_argument("--single-agent", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-seconds", type=float, default=300.0, help="cap on the cold run per feeder")
    args = parser.parse_args()
    torch.set_num_threads(1)
    mode = "single agent" if args.single_agent else "multi-agent"
    print(f"RestorationEnv, masked, {mode}, horizon {args.horizon}, torch threads 1")
    for name in args.feeders:
        if not spec_path(name).is_file():
            print(f"\n{name}: skipped (no spec at {spec_path(name)})")
            continue
        bench(name, args)


if __name__ == "__main__":
    main()
