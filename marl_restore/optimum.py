"""Verified optimum of a restoration case, checked in OpenDSS: exact enumeration of breaker states
for small cases, the LinDistFlow MILP (``marl_restore.milp``) above ``max_enumeration_states``.

Results are cached in the user cache so training runs compare against the same number without
recomputing it, under a key over everything that decides the answer (:func:`cache_key`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import sys
import tempfile
import time
from importlib.metadata import version
from pathlib import Path

from .config import Config
from .errors import ConfigError
from .grid import RestorationGrid
from .grid.feeders import default_cache_dir, file_digests, manifest_files

# Part of the cache key. Bump it whenever a change to the engine (grid/engine.py), the MILP
# (milp.py) or the search here can change the optimum of a case: older cache entries are then unused.
OPTIMUM_MODEL_VERSION = 2
# Their versions are part of the cache key too: this package, the power flow, the MILP solver.
KEY_DISTRIBUTIONS = ("marl_restore", "opendssdirect.py", "dss-python", "highspy")
# A cache entry without these is foreign or damaged, and is solved again.
ENTRY_KEYS = ("cache_key", "method", "feasible", "optimum_weighted", "optimum_kw", "optimum_rated_kw",
              "optimum_state", "upper_bound_weighted", "seconds")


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


METHODS = ("auto", "enumeration", "milp")
MILP_DEFAULTS = {"gap": 1e-4, "max_nodes": 100, "time_limit": 60.0, "max_rounds": 100}


def optimum_summary(grid: RestorationGrid, found: dict) -> dict:
    best = found["best"]
    return {
        "feeder": grid.spec.name,
        "description": grid.spec.description,
        "coupling": grid.spec.coupling,
        "method": found["method"],
        "feasible": best.feasible,  # False only when no state at all passes (nothing restorable)
        "available_kw": grid.available_kw,
        "controllable_kw": grid.controllable_kw,
        "controllable_weighted": grid.controllable_weighted,
        "critical_kw": float(grid.load_rated_kw[grid.load_weight > 1].sum()),  # rated kW weighing above 1
        "optimum_weighted": best.restored_weighted,
        "optimum_kw": best.restored_kw,
        "optimum_rated_kw": best.restored_rated_kw,
        "optimum_pct_of_generation": 100.0 * best.restored_rated_kw / grid.available_kw if grid.available_kw else 0.0,
        "optimum_losses_kw": best.losses_kw,
        "optimum_state": list(best.state),
        "closed_breakers": [b for b, s in zip(grid.breaker_names, best.state) if s],
        "optimum_v_min": best.v_min,
        "optimum_v_max": best.v_max,
        "der_kw": dict(zip(grid.der_names, best.der_kw)),
        "states_checked": found.get("states_checked"),
        "states_feasible": found.get("states_feasible"),
        # enumeration is exact (its optimum is the bound); the MILP reports its first solve's bound
        "upper_bound_weighted": found.get("upper_bound_weighted", best.restored_weighted),
        "milp_gap": found.get("milp_gap"),
        "milp_rounds": found.get("milp_rounds"),
        "milp_solves": found.get("milp_solves"),
        "milp_build_seconds": found.get("milp_build_seconds"),
        "milp_solve_seconds": found.get("milp_solve_seconds"),
        "milp_loss_allowance_kw": found.get("milp_loss_allowance_kw"),
        "milp_history": found.get("milp_history"),
        "verify_seconds": found.get("verify_seconds"),
        "limits": {
            "voltage_pu": list(grid.spec.limits.voltage_pu),
            "line_rating": grid.spec.limits.line_rating,
            "transformer_rating": grid.spec.limits.transformer_rating,
        },
    }


def optimum_cache_dir() -> Path:
    return Path(os.environ.get("MARL_RESTORE_CACHE", default_cache_dir().parent)) / "optimum"


def feeder_file_digests(grid: RestorationGrid) -> dict[str, str | None]:
    """SHA-256 of the files OpenDSS reads for this case, as they are on disk: every manifest file of the
    feeder folder (the case-fix copies included), the master and the bus coordinates."""
    spec = grid.spec
    return file_digests(grid.feeder_root, [*manifest_files(spec.feeder_dir), spec.master, *filter(None, [spec.bus_coords])])


def cache_key(grid: RestorationGrid, method: str, options: dict) -> str:
    """SHA-256 over the parsed spec (coupling and limits included, not the path it came from), the active
    scenario, the feeder files on disk, the method and its options, and the code versions."""
    spec = dataclasses.asdict(grid.spec)
    del spec["source"]
    inputs = {"spec": spec, "scenario": grid.scenario.key, "feeder_files": feeder_file_digests(grid), "method": method,
              "options": options,
              "model_version": OPTIMUM_MODEL_VERSION, "versions": {d: version(d) for d in KEY_DISTRIBUTIONS}}
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()


def read_entry(path: Path, key: str) -> dict | None:
    """The cached summary at ``path``; None when there is none, or it is unreadable or not this key's."""
    try:
        entry = json.loads(path.read_bytes())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):  # truncated or garbage (UnicodeDecodeError is a ValueError)
        entry = None
    if isinstance(entry, dict) and entry.get("cache_key") == key and set(ENTRY_KEYS) <= entry.keys():
        return entry
    print(f"marl_restore: optimum cache entry {path} is unreadable or foreign; solving again", file=sys.stderr)
    return None


def write_entry(path: Path, summary: dict) -> None:
    """Atomic: a temporary file in the same folder, then os.replace. Parallel writers of one key each
    replace the whole file, so a reader sees one complete entry (or none)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(_plain(summary), f, indent=2)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def milp_options(milp: dict | None) -> dict:
    """MILP_DEFAULTS updated with ``milp``, each value of its default's type."""
    opts = {**MILP_DEFAULTS, **(milp or {})}
    unknown = set(opts) - set(MILP_DEFAULTS)
    if unknown:
        raise ConfigError(f"optimum.milp: unknown key '{sorted(unknown)[0]}' (allowed: {sorted(MILP_DEFAULTS)})")
    for k, v in opts.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(f"optimum.milp.{k}: expected a number, got {v!r}")
    return {k: type(MILP_DEFAULTS[k])(v) for k, v in opts.items()}


def resolve_method(grid: RestorationGrid, method: str, max_states: int) -> str:
    if method not in METHODS:
        raise ConfigError(f"optimum.method: '{method}' is not one of {list(METHODS)}")
    if method == "auto":
        return "enumeration" if 2 ** len(grid.breaker_names) <= max_states else "milp"
    return method


def solve_optimum(grid: RestorationGrid, max_states: int = 1 << 20, use_cache: bool = True,
                  method: str = "auto", milp: dict | None = None) -> dict:
    """The optimum summary for this grid's spec, from the cache when it was computed before.

    ``method``: enumeration (every state solved), milp, or auto (enumeration when 2^n <= max_states).
    ``milp``: options for the MILP (keys of MILP_DEFAULTS).
    The summary says whether it came from the cache (``cached``) and under which ``cache_key``.
    """
    method = resolve_method(grid, method, max_states)
    opts = milp_options(milp)
    # Enumeration is exact: no option changes its answer (max_states only gates it, or picks the method).
    key = cache_key(grid, method, opts if method == "milp" else {})
    path = optimum_cache_dir() / f"{grid.spec.name}-{grid.spec.coupling}-{grid.scenario.name}-{method}-{key}.json"
    entry = read_entry(path, key) if use_cache else None
    if entry is not None:
        return {**entry, "cached": True}
    start = time.perf_counter()
    if method == "enumeration":
        found = enumerate_optimum(grid, max_states)
    else:
        from .milp import solve_milp

        found = solve_milp(grid, mip_rel_gap=opts["gap"], mip_max_nodes=opts["max_nodes"],
                           time_limit=opts["time_limit"], max_rounds=opts["max_rounds"])
    summary = optimum_summary(grid, found)
    # Re-check the answer on a fresh solve (no cache) before it is trusted.
    t = time.perf_counter()
    check = grid.evaluate_fresh(summary["optimum_state"])
    if method == "enumeration":
        summary["verify_seconds"] = time.perf_counter() - t
    if summary["feasible"] and (not check.feasible
                                or abs(check.restored_weighted - summary["optimum_weighted"]) > 1e-6):
        raise RuntimeError(f"optimum of {grid.spec.name} failed its OpenDSS re-check: {check.violations}")
    summary["seconds"] = time.perf_counter() - start
    summary["cache_key"] = key
    if use_cache:
        write_entry(path, summary)
    summary["cached"] = False
    return summary


def _plain(value):
    """JSON-safe copy (numpy scalars from the solvers become floats)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        return value.item()
    return value


def optimum_from_config(grid: RestorationGrid, cfg: Config) -> dict:
    """The optimum with the ``optimum`` config section's method and MILP options."""
    opt = cfg.optimum
    return solve_optimum(grid, opt.max_enumeration_states, opt.cache, opt.method, dataclasses.asdict(opt.milp))


def optimum_task(cfg: Config) -> dict:
    grid = RestorationGrid.from_config(cfg)
    start = time.perf_counter()
    summary = optimum_from_config(grid, cfg)
    summary = {"task": "optimum", **_plain(summary), "seconds": summary.get("seconds", time.perf_counter() - start),
               "status": "complete"}
    bound = summary["upper_bound_weighted"]
    gap = f", bound {bound:.1f} (gap {100 * (bound - summary['optimum_weighted']) / bound:.2f}%)" if bound else ""
    rounds = f", {summary['milp_rounds']} MILP round(s)" if summary.get("milp_rounds") else ""
    cached = " (from the cache)" if summary["cached"] else ""
    print(f"{grid.spec.name} ({grid.spec.coupling}) optimum by {summary['method']}: "
          f"{summary['optimum_weighted']:.1f} weighted of {summary['controllable_weighted']:.1f} | "
          f"{summary['optimum_rated_kw']:.1f} kW rated ({summary['optimum_kw']:.1f} kW served, "
          f"{summary['optimum_pct_of_generation']:.2f}% of {summary['available_kw']:.0f} kW; "
          f"{summary['critical_kw']:.0f} kW critical){gap}{rounds}, "
          f"closed: {', '.join(summary['closed_breakers']) or 'none'}{cached}")
    return summary
