"""Per-scenario optima serial against worker processes (optimum.parallel.fill_optima): wall seconds,
speed-up, and whether every summary is the same (timings aside).

    python benchmarks/bench_parallel.py ieee123 --scenarios 20 --workers 2 [--solver highs|scip]
"""

from __future__ import annotations

import argparse
import os
import time

from marl_restore.config import compose
from marl_restore.optimum import fill_optima

TIMINGS = ("seconds", "milp_build_seconds", "milp_solve_seconds", "verify_seconds", "cached")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("feeder")
    parser.add_argument("--scenarios", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--solver", default="highs")
    parser.add_argument("--time-limit", type=float, default=900.0)
    args = parser.parse_args()
    cfg = compose([f"feeder={args.feeder}", "scenario=random", "optimum.cache=false",
                   f"optimum.milp.solver={args.solver}", f"optimum.milp.time_limit={args.time_limit}"])
    indices = list(range(args.scenarios))
    runs = {}
    for workers in (1, args.workers):
        begin = time.perf_counter()
        runs[workers] = fill_optima(cfg, indices, workers=workers)
        seconds = time.perf_counter() - begin
        statuses = {s: sum(r["status"] == s for r in runs[workers]) for s in {r["status"] for r in runs[workers]}}
        print(f"{args.feeder} {args.solver} workers={workers}: {seconds:.1f} s wall for {len(indices)} scenarios, "
              f"{statuses}, load average {os.getloadavg()[0]:.1f}", flush=True)
        runs[workers, "s"] = seconds
    same = all({k: v for k, v in a.items() if k not in TIMINGS} == {k: v for k, v in b.items() if k not in TIMINGS}
               for a, b in zip(runs[1], runs[args.workers]))
    print(f"speed-up {runs[1, 's'] / runs[args.workers, 's']:.2f}x with {args.workers} workers; "
          f"same summaries: {same}")


if __name__ == "__main__":
    main()
