"""Verified optimum of a restoration case: exact enumeration of breaker states, checked in OpenDSS.

Results are cached per spec (content, coupling, limits) in the user cache so training runs compare
against the same number without recomputing it.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import time
from pathlib import Path

from omegaconf import DictConfig

from .build import make_grid
from .errors import ConfigError
from .grid import RestorationGrid
from .grid.feeders import default_cache_dir


def spec_fingerprint(grid: RestorationGrid) -> str:
    return hashlib.sha256(repr(grid.spec).encode()).hexdigest()[:16]


def enumerate_optimum(grid: RestorationGrid, max_states: int = 1 << 20) -> dict:
    """Every breaker state solved in OpenDSS; the best feasible one by weighted restored load."""
    n = len(grid.breaker_names)
    if 2 ** n > max_states:
        raise ConfigError(f"optimum.max_enumeration_states: {grid.spec.name} has 2^{n} states, above {max_states}")
    best = grid.evaluate(grid.post_outage_state)
    feasible = 0
    for state in itertools.product((0, 1), repeat=n):
        result = grid.evaluate(state)
        if not result.feasible:
            continue
        feasible += 1
        # Ties: prefer more served kW, then fewer closed breakers.
        key = (round(result.restored_weighted, 6), round(result.restored_kw, 6), -sum(state))
        if key > (round(best.restored_weighted, 6), round(best.restored_kw, 6), -sum(best.state)):
            best = result
    return {"method": "enumeration", "states_checked": 2 ** n, "states_feasible": feasible, "best": best}


def optimum_summary(grid: RestorationGrid, found: dict) -> dict:
    best = found["best"]
    return {
        "feeder": grid.spec.name,
        "coupling": grid.spec.coupling,
        "method": found["method"],
        "available_kw": grid.available_kw,
        "controllable_kw": grid.controllable_kw,
        "optimum_weighted": best.restored_weighted,
        "optimum_kw": best.restored_kw,
        "optimum_rated_kw": best.restored_rated_kw,
        "optimum_pct_of_generation": 100.0 * best.restored_rated_kw / grid.available_kw,
        "optimum_losses_kw": best.losses_kw,
        "optimum_state": list(best.state),
        "closed_breakers": [b for b, s in zip(grid.breaker_names, best.state) if s],
        "optimum_v_min": best.v_min,
        "optimum_v_max": best.v_max,
        "der_kw": dict(zip(grid.der_names, best.der_kw)),
        "states_checked": found.get("states_checked"),
        "states_feasible": found.get("states_feasible"),
        "limits": {
            "voltage_pu": list(grid.spec.limits.voltage_pu),
            "line_rating": grid.spec.limits.line_rating,
            "transformer_rating": grid.spec.limits.transformer_rating,
        },
    }


def optimum_cache_dir() -> Path:
    return Path(os.environ.get("MARL_RESTORE_CACHE", default_cache_dir().parent)) / "optimum"


def solve_optimum(grid: RestorationGrid, max_states: int = 1 << 20, use_cache: bool = True) -> dict:
    """The optimum summary for this grid's spec, from the cache when it was computed before."""
    path = optimum_cache_dir() / f"{grid.spec.name}-{grid.spec.coupling}-{spec_fingerprint(grid)}.json"
    if use_cache and path.is_file():
        summary = json.loads(path.read_text())
        summary["cached"] = True
        return summary
    start = time.perf_counter()
    found = enumerate_optimum(grid, max_states)
    summary = optimum_summary(grid, found)
    summary["seconds"] = time.perf_counter() - start
    # Re-check the answer on a fresh solve (no cache) before it is trusted.
    check = grid.evaluate_fresh(summary["optimum_state"])
    if not check.feasible or abs(check.restored_weighted - summary["optimum_weighted"]) > 1e-6:
        raise RuntimeError(f"optimum of {grid.spec.name} failed its OpenDSS re-check: {check.violations}")
    if use_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary, indent=2))
    summary["cached"] = False
    return summary


def optimum_task(cfg: DictConfig) -> dict:
    grid = make_grid(cfg)
    start = time.perf_counter()
    summary = solve_optimum(grid, cfg.optimum.max_enumeration_states, cfg.optimum.cache)
    summary = {"task": "optimum", **summary, "seconds": summary.get("seconds", time.perf_counter() - start),
               "status": "complete"}
    print(f"{grid.spec.name} ({grid.spec.coupling}) optimum by {summary['method']}: "
          f"{summary['optimum_rated_kw']:.1f} kW rated ({summary['optimum_kw']:.1f} kW served, "
          f"{summary['optimum_pct_of_generation']:.2f}% of {summary['available_kw']:.0f} kW), "
          f"closed: {', '.join(summary['closed_breakers'])}")
    return summary
