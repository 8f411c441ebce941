"""Proven optimum of a restoration case, checked in OpenDSS: exact enumeration of breaker states for
small cases (``enumerate.py``), the bound MILP with its OpenDSS proof loop above
``max_enumeration_states`` (``milp/``). Status ``optimal`` (proven within ``optimum.milp.gap``),
``bounded`` (the budget ended first: ``upper_bound_weighted`` bounds every state) or ``infeasible``.

Results are cached in the user cache (``cache.py``) so training runs compare against the same number
without recomputing it; an entry is believed when it is signed with the reader's key (``signature.py``)
and holds up against a fresh OpenDSS solve of its state (``evidence.py``). :class:`ScenarioOptima`
solves one grid's scenarios one after another with the MILP built once and warm-started (task=evaluate,
task=benchmark).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time

from ..config import Config, MILPConfig, merged
from ..errors import ConfigError
from ..grid import RestorationGrid
from .cache import (ENTRY_KEYS, cache_key, entry_path, feeder_file_digests, optimum_cache_dir, plain, read_entry,
                    write_entry)
from .enumerate import enumerate_optimum
from .evidence import agrees, entry_problem
from .signature import cache_secret

__all__ = ["ENTRY_KEYS", "cache_key", "enumerate_optimum", "feeder_file_digests", "fill_optima", "milp_options",
           "optimum_cache_dir",
           "optimum_from_config", "optimum_summary", "read_entry", "resolve_method", "solve_optimum",
           "ScenarioOptima", "write_entry"]

METHODS = ("auto", "enumeration", "milp")
MILP_SOLVERS = ("highs", "scip")


def milp_options(milp: dict | None) -> dict:
    """conf/config.yaml's optimum.milp section updated with ``milp`` (keys of MILPConfig)."""
    fields = {f.name: f.type for f in dataclasses.fields(MILPConfig)}
    unknown = set(milp or {}) - set(fields)
    if unknown:
        raise ConfigError(f"optimum.milp: unknown key '{sorted(unknown)[0]}' (keys: {sorted(fields)})")
    opts = {**default_milp_options(), **(milp or {})}
    if opts["solver"] not in MILP_SOLVERS:
        raise ConfigError(f"optimum.milp.solver: '{opts['solver']}' is not one of {list(MILP_SOLVERS)}")
    for k, v in opts.items():
        if k != "solver" and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise ConfigError(f"optimum.milp.{k}: expected a number, got {v!r}")
    return {k: (v if k == "solver" else int(v) if fields[k] in (int, "int") else float(v)) for k, v in opts.items()}


def resolve_method(grid: RestorationGrid, method: str, max_states: int) -> str:
    if method not in METHODS:
        raise ConfigError(f"optimum.method: '{method}' is not one of {list(METHODS)}")
    if method == "auto":
        return "enumeration" if 2 ** len(grid.breaker_names) <= max_states else "milp"
    return method


def optimum_summary(grid: RestorationGrid, found: dict) -> dict:
    """What results.json and the cache hold. An infeasible case restores nothing (0 weighted, 0 kW)."""
    best, ok = found["best"], found["status"] != "infeasible"
    weighted, kw, rated = (best.restored_weighted, best.restored_kw, best.restored_rated_kw) if ok else (0.0, 0.0, 0.0)
    closed = [b for b, s in zip(grid.breaker_names, best.state) if s] if ok else []
    return {
        "feeder": grid.spec.name, "description": grid.spec.description, "coupling": grid.spec.coupling,
        "der_rating": grid.spec.limits.der_rating, "method": found["method"], "status": found["status"],
        "feasible": ok, "available_kw": grid.available_kw, "always_on_kw": grid.always_on_kw,
        "controllable_kw": grid.controllable_kw, "controllable_weighted": grid.controllable_weighted,
        "critical_kw": float(grid.load_rated_kw[grid.load_weight > 1].sum()),  # rated kW weighing above 1
        "restored_weighted": weighted, "restored_kw": kw, "upper_bound_weighted": found["upper_bound_weighted"],
        "optimum_weighted": weighted, "optimum_kw": kw, "optimum_rated_kw": rated,
        "optimum_pct_of_generation": 100.0 * rated / grid.available_kw if grid.available_kw else 0.0,
        "optimum_losses_kw": best.losses_kw if ok else 0.0, "optimum_state": list(best.state if ok else
                                                                                  grid.post_outage_state),
        "closed_breakers": closed, "optimum_v_min": best.v_min, "optimum_v_max": best.v_max,
        "der_kw": dict(zip(grid.der_names, best.der_kw)), "der_phase_loading": dict(zip(grid.der_names,
                                                                                         best.der_phase_loading)),
        "states_checked": found.get("states_checked"), "states_feasible": found.get("states_feasible"),
        "rounds": found.get("milp_rounds", 0), "milp_rounds": found.get("milp_rounds"),
        "milp_solver": found.get("solver"), "milp_nodes": found.get("nodes"),
        "milp_cuts": found.get("cuts"), "milp_cuts_consistent": found.get("cuts_consistent"),
        "milp_rows_consistent": found.get("rows_consistent"),
        "milp_build_seconds": found.get("milp_build_seconds"), "milp_solve_seconds": found.get("milp_solve_seconds"),
        "verify_seconds": found.get("verify_seconds"),
        "limits": dataclasses.asdict(grid.spec.limits),
    }


def solve_optimum(grid: RestorationGrid, max_states: int = 1 << 20, use_cache: bool = True,
                  method: str = "auto", milp: dict | None = None, reuse: "ScenarioOptima | None" = None) -> dict:
    """The optimum summary for this grid's spec and scenario, from the cache when it was computed before.

    ``method``: enumeration (every state solved), milp, or auto (enumeration when 2^n <= max_states).
    ``milp``: MILP options over the conf/config.yaml defaults (MILPConfig's fields).
    ``reuse``: the MILP of :class:`ScenarioOptima` (built once, warm-started) instead of a fresh one.
    The summary says whether it came from the cache (``cached``) and under which ``cache_key``. With the
    cache, a key file that cannot be used (:func:`.signature.cache_secret`) is a ConfigError first.
    """
    method, opts, key, path = _cache_slot(grid, max_states, method, milp)
    secret = cache_secret() if use_cache else None  # a bad key file is one error line before any solve
    entry = believed_entry(grid, read_entry(path, key, secret), path) if use_cache else None
    if entry is not None:
        return {**entry, "cached": True}
    start = time.perf_counter()
    if method == "enumeration":
        found = enumerate_optimum(grid, max_states)
    else:
        from .milp import solve_milp

        found = reuse.milp(opts) if reuse is not None else solve_milp(grid, **opts)
    summary = plain(optimum_summary(grid, found))
    _recheck(grid, summary)
    summary["seconds"] = time.perf_counter() - start
    summary["cache_key"] = key
    if use_cache:
        write_entry(path, summary, secret)
    summary["cached"] = False
    return summary


class ScenarioOptima:
    """The optimum of ``grid``'s active scenario, called once per scenario: ``solve_optimum`` with its
    cache consulted and written exactly as there (same key), but the MILP's network and island models
    read and built at the first MILP solve and reused for every later scenario (``Network.refresh``,
    ``IslandModel.set_scenario``: the rows of a fresh build), and ``warm_start(grid)`` (a feasible
    breaker state, e.g. the greedy's; called only when a MILP solve is due) as the first answer and
    HiGHS's first incumbent. The proof is the fresh solve's: status, bound and gap rule unchanged."""

    def __init__(self, grid: RestorationGrid, max_states: int = 1 << 20, use_cache: bool = True,
                 method: str = "auto", milp: dict | None = None, warm_start=None):
        self.grid, self.max_states, self.use_cache, self.method = grid, max_states, use_cache, method
        self.options, self.warm_start = milp, warm_start
        self.net = self.models = None

    @classmethod
    def from_config(cls, grid: RestorationGrid, cfg: Config, warm_start=None) -> "ScenarioOptima":
        opt = cfg.optimum
        return cls(grid, opt.max_enumeration_states, opt.cache, opt.method, dataclasses.asdict(opt.milp), warm_start)

    def __call__(self) -> dict:
        return solve_optimum(self.grid, self.max_states, self.use_cache, self.method, self.options, reuse=self)

    def milp(self, opts: dict) -> dict:
        from .milp import solve_milp

        start = None if self.warm_start is None else tuple(self.warm_start(self.grid))
        found = solve_milp(self.grid, **opts, net=self.net, models=self.models, start=start)
        self.net, self.models = found["network"], found["models"]
        return found


def _cache_slot(grid: RestorationGrid, max_states: int, method: str, milp: dict | None):
    """(method, MILP options, cache key, entry path) of an optimum request."""
    method = resolve_method(grid, method, max_states)
    opts = milp_options(milp)
    # Enumeration is exact: no option changes its answer (max_states only gates it, or picks the method).
    key = cache_key(grid, method, opts if method == "milp" else {})
    return method, opts, key, entry_path(grid, method, key)


def cached_optimum(grid: RestorationGrid, cfg: Config) -> dict | None:
    """The cached optimum summary for the config's ``optimum`` section, or None (nothing is solved)."""
    opt = cfg.optimum
    _, _, key, path = _cache_slot(grid, opt.max_enumeration_states, opt.method, dataclasses.asdict(opt.milp))
    return believed_entry(grid, read_entry(path, key), path)


# Summary keys that come from the solver's run (statistics), not from the grid and the answer's state
SOLVER_KEYS = ("milp_solver", "milp_nodes", "states_checked", "states_feasible", "rounds", "milp_rounds", "milp_cuts",
               "milp_cuts_consistent",
               "milp_rows_consistent", "milp_build_seconds", "milp_solve_seconds", "verify_seconds")


def believed_entry(grid: RestorationGrid, entry: dict | None, path) -> dict | None:
    """A cache entry that holds up against one fresh OpenDSS solve of its state (:mod:`.evidence`), every
    figure it shows agreeing with those re-derived from that solve; None (with one warning) when it does
    not. Leaves the grid's engine in its active scenario (a fresh solve changes only the breaker state)."""
    if entry is None:
        return None
    problem, result = entry_problem(grid, entry)
    if problem:
        print(f"marl_restore: optimum cache entry {path} is not believed ({problem}); solving again", file=sys.stderr)
        return None
    found = {"best": result, "method": entry["method"], "status": entry["status"],
             "upper_bound_weighted": entry["upper_bound_weighted"]}
    fresh = plain(optimum_summary(grid, found))
    differs = next((k for k, v in fresh.items() if k not in SOLVER_KEYS and not agrees(entry.get(k), v)), None)
    if differs:
        print(f"marl_restore: optimum cache entry {path} is not believed ({differs} {entry.get(differs)!r} disagrees "
              f"with its state's {fresh[differs]!r}); solving again", file=sys.stderr)
        return None
    return entry  # as written: the same figures, to the bit, as the solve that wrote it


def _recheck(grid: RestorationGrid, summary: dict) -> None:
    """The answer on a fresh solve (no cache) before it is trusted."""
    if not summary["feasible"]:
        return
    check = grid.evaluate_fresh(summary["optimum_state"])
    if not check.feasible or abs(check.restored_weighted - summary["optimum_weighted"]) > 1e-6:
        raise RuntimeError(f"optimum of {grid.spec.name} failed its OpenDSS re-check: {check.violations}")


def default_milp_options() -> dict:
    """conf/config.yaml's optimum.milp section (the one place its defaults are written)."""
    return dict(_default_milp_options())


@functools.cache
def _default_milp_options() -> dict:
    import yaml
    from importlib import resources

    text = resources.files("marl_restore.conf").joinpath("config.yaml").read_text()
    return dataclasses.asdict(merged(MILPConfig, "optimum.milp.", yaml.safe_load(text)["optimum"]["milp"]))


def optimum_from_config(grid: RestorationGrid, cfg: Config) -> dict:
    """The optimum with the ``optimum`` config section's method and MILP options."""
    opt = cfg.optimum
    return solve_optimum(grid, opt.max_enumeration_states, opt.cache, opt.method, dataclasses.asdict(opt.milp))


from .parallel import fill_optima  # noqa: E402  (it uses ScenarioOptima above)
