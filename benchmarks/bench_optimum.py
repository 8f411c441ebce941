"""Optimum per case and coupling mode: method, restored kW, bound, gap, MILP and OpenDSS-check times.

    python benchmarks/bench_optimum.py [ieee13 ieee123 ieee8500] [--method auto|enumeration|milp]
"""

from __future__ import annotations

import argparse
import time

from marl_restore.grid import RestorationGrid
from marl_restore.optimum import solve_optimum


def bench(name: str, coupling: str, method: str) -> dict:
    start = time.perf_counter()
    grid = RestorationGrid(name, coupling=coupling)
    build = time.perf_counter() - start
    s = solve_optimum(grid, method=method, use_cache=False)
    return {"case": name, "mode": coupling, "method": s["method"], "ctrl_kw": s["controllable_kw"],
            "der_kw": s["available_kw"], "opt_kw": s["optimum_rated_kw"], "pct": s["optimum_pct_of_generation"],
            "bound": s["upper_bound_weighted"], "gap_pct": 100 * (s["upper_bound_weighted"] - s["optimum_weighted"])
            / max(s["upper_bound_weighted"], 1e-9), "rounds": s["rounds"], "status": s["status"],
            "solve_s": s["milp_solve_seconds"] or 0.0, "verify_s": s["verify_seconds"] or 0.0,
            "total_s": build + s["seconds"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="*", default=["ieee13", "ieee123", "ieee8500"])
    parser.add_argument("--method", default="auto")
    args = parser.parse_args()
    rows = [bench(c, m, args.method) for c in args.cases for m in ("networked", "isolated")]
    head = ("case", "mode", "method", "ctrl_kw", "der_kw", "opt_kw", "pct", "bound", "gap_pct", "status", "rounds",
            "solve_s", "verify_s", "total_s")
    print(" ".join(f"{h:>11}" for h in head))
    for r in rows:
        print(" ".join(f"{r[h]:>11.2f}" if isinstance(r[h], float) else f"{r[h]:>11}" for h in head))


if __name__ == "__main__":
    main()
