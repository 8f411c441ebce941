"""The per-scenario optimum by each MILP solver side by side: the same test-split scenarios of the random
distribution, both solvers in one process, alternating per scenario (so machine load falls on both).

Each solver gets its own reused, warm-started MILP (``ScenarioOptima``, as task=evaluate runs it; no
result cache), the warm start ``greedy_multi``'s state, computed once per scenario and not counted in
the seconds. Prints one line per scenario and solver, then per solver: statuses, median and mean
seconds, and the ratios (first solver / each other, median and mean seconds).

    python benchmarks/bench_solvers.py ieee8500 --scenarios 10 --time-limit 60 [--solvers highs scip]
        [--coupling networked] [--first 0] [--json out.json]
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import time

from marl_restore.config import ScenarioConfig, group_defaults
from marl_restore.grid import RestorationGrid
from marl_restore.grid.scenario import ScenarioSampler, draw_scenario
from marl_restore.optimum import ScenarioOptima
from marl_restore.policies import greedy_multi_plan


def random_test_split(seed: int = 0) -> ScenarioSampler:
    """conf/scenario/random.yaml's distribution, test split (task=evaluate's default scenarios)."""
    s = group_defaults(ScenarioConfig, "scenario/random.yaml")
    return ScenarioSampler(der_available=tuple(s.der_available), load_scale=tuple(s.load_scale),
                           priority_probability=s.priority_probability, priority_weight=tuple(s.priority_weight),
                           stuck_open=s.stuck_open, faulted=s.faulted, seed=seed, split="test")


def compare(name: str, indices, solvers, time_limit: float, coupling: str | None = None, der_rating=None,
            weights: str = "spec", seed: int = 0, echo=print) -> list[dict]:
    """One row per scenario and solver: status, weighted answer and bound, seconds."""
    options = {k: v for k, v in (("coupling", coupling), ("der_rating", der_rating)) if v}
    grid = RestorationGrid(name, weights=weights, **options)
    draws = random_test_split(seed)
    warm = {}
    optima = {s: ScenarioOptima(grid, use_cache=False, method="milp",
                                milp={"solver": s, "time_limit": time_limit},
                                warm_start=lambda g: warm["state"]) for s in solvers}
    rows = []
    for n, index in enumerate(indices):
        scenario = draw_scenario(grid, draws, index)
        begin = time.perf_counter()
        warm["state"] = tuple(greedy_multi_plan(grid)["state"])
        greedy_seconds = time.perf_counter() - begin
        order = solvers if n % 2 == 0 else solvers[::-1]
        for solver in order:
            grid.set_scenario(scenario)
            s = optima[solver]()
            row = {"scenario": index, "solver": solver, "status": s["status"], "answer": s["optimum_weighted"],
                   "bound": s["upper_bound_weighted"], "seconds": s["seconds"], "rounds": s["rounds"],
                   "cuts": s["milp_cuts"], "greedy_seconds": greedy_seconds}
            rows.append(row)
            echo(f"{name} test-{index:<3} {solver:>5} {row['status']:>8} answer {row['answer']:10.2f} bound "
                 f"{row['bound']:10.2f} gap {100 * (row['bound'] - row['answer']) / max(row['bound'], 1e-9):6.3f} % "
                 f"{row['seconds']:7.2f} s rounds {row['rounds']} cuts {row['cuts']}")
    return rows


def summary(rows: list[dict], solvers) -> dict:
    out = {}
    for solver in solvers:
        mine = [r for r in rows if r["solver"] == solver]
        secs = [r["seconds"] for r in mine]
        out[solver] = {"statuses": dict(collections.Counter(r["status"] for r in mine)),
                       "median_seconds": statistics.median(secs), "mean_seconds": statistics.mean(secs)}
    first = solvers[0]
    for solver in solvers[1:]:
        out[f"{first}/{solver}"] = {k: out[first][k] / max(out[solver][k], 1e-9)
                                    for k in ("median_seconds", "mean_seconds")}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("feeder")
    parser.add_argument("--scenarios", type=int, default=10)
    parser.add_argument("--first", type=int, default=0)
    parser.add_argument("--time-limit", type=float, default=60.0)
    parser.add_argument("--solvers", nargs="+", default=["highs", "scip"])
    parser.add_argument("--coupling", default=None)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    indices = range(args.first, args.first + args.scenarios)
    rows = compare(args.feeder, indices, args.solvers, args.time_limit, args.coupling, echo=lambda m: print(m, flush=True))
    out = summary(rows, args.solvers)
    for key, value in out.items():
        print(key, json.dumps(value))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "rows": rows, "summary": out}, f, indent=1)


if __name__ == "__main__":
    main()
