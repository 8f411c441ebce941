"""Grid-layer timings: stock compile, case build, one evaluation, a cache hit. Prints medians.

    python benchmarks/bench_grid.py [ieee13 ieee123 ieee8500] [--states 50]
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import time

import opendssdirect

from marl_restore.grid import RestorationGrid, ensure_feeder, load_spec
from marl_restore.grid.spec import spec_path


def median_ms(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def stock_compile_ms(spec, repeat: int) -> float:
    master = ensure_feeder(spec.feeder_dir).parent / spec.master
    dss = opendssdirect.NewContext()
    cwd = os.getcwd()

    def compile_once():
        dss.Text.Command(f'compile "{master}"')
        os.chdir(cwd)

    return median_ms(compile_once, repeat)


def bench(name: str, states: int, seed: int = 0) -> dict:
    spec = load_spec(name)
    rng = random.Random(seed)
    figures = {"feeder": name, "compile_ms": stock_compile_ms(spec, 5)}
    start = time.perf_counter()
    grid = RestorationGrid(spec)
    figures["build_ms"] = 1e3 * (time.perf_counter() - start)
    n = len(grid.breaker_names)
    # Sparse random states (a few closed breakers), as met during restoration.
    samples = [tuple(int(rng.random() < 0.2) for _ in range(n)) for _ in range(states)]
    times = []
    for s in samples:
        t = time.perf_counter()
        grid.evaluate_fresh(s)
        times.append(time.perf_counter() - t)
    figures["evaluate_ms"] = 1e3 * statistics.median(times)
    for s in samples:
        grid.evaluate(s)
    figures["cache_hit_us"] = 1e3 * median_ms(lambda: grid.evaluate(samples[0]), 1000)
    figures["breakers"] = n
    return figures


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("feeders", nargs="*", default=["ieee13", "ieee123", "ieee8500"])
    parser.add_argument("--states", type=int, default=50)
    args = parser.parse_args()
    print(f"{'feeder':10} {'breakers':>8} {'compile ms':>11} {'build ms':>9} {'evaluate ms':>12} {'cache hit us':>13}")
    for name in args.feeders:
        if not spec_path(name).is_file():
            print(f"{name:10} (no spec, skipped)")
            continue
        f = bench(name, args.states)
        print(f"{name:10} {f['breakers']:8d} {f['compile_ms']:11.1f} {f['build_ms']:9.1f} "
              f"{f['evaluate_ms']:12.2f} {f['cache_hit_us']:13.2f}")


if __name__ == "__main__":
    main()
