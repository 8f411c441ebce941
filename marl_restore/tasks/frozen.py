"""A frozen benchmark: a feeder's held-out scenarios and their optima in one versioned JSON file, written by
``task=freeze`` (:mod:`.freeze`).

The file (``format`` :data:`FORMAT`, ``format_version`` :data:`FORMAT_VERSION`) holds ``feeder`` (the spec's
name, coupling, DER rating and weights, the spec file's and the feeder files' SHA-256 and ``spec_digest``
over them and the parsed spec), ``optimum`` (``model_version``: OPTIMUM_MODEL_VERSION, the method and MILP
options), ``scenario_distribution`` (the ``scenario`` section), ``split``, ``seed``, ``count`` and
``scenarios``: per scenario its ``name``, its ``definition`` by element name (each DER's available
fraction, each load's demand scale and weight, the stuck-open breakers, each faulted section as the
breaker it lies behind, its buses and its loads) and its ``optimum`` (status ``optimal`` or ``bounded``, the weighted
value, the upper bound, the state as closed breaker names, method and solver).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from importlib.metadata import version
from pathlib import Path

from ..config import Config
from ..grid import RestorationGrid
from ..grid.feeders import sha256
from ..grid.scenario import Scenario
from ..optimum import feeder_file_digests
from ..optimum.cache import KEY_DISTRIBUTIONS, OPTIMUM_MODEL_VERSION

FORMAT = "marl_restore.frozen_scenarios"
FORMAT_VERSION = 1  # bump when a field changes meaning or goes; a reader refuses other versions
MAX_FROZEN_BYTES = 64 << 20  # a frozen file or a plans file (IEEE123: about 5 KB a frozen scenario)
OPTIMUM_FIELDS = ("status", "optimum_weighted", "upper_bound_weighted", "optimum_rated_kw", "optimum_kw", "seconds")


def spec_digest(grid: RestorationGrid) -> dict:
    """The spec file's and the feeder files' SHA-256, and ``spec_digest`` over them and the parsed spec
    (coupling, DER rating and weights as the grid applies them)."""
    source = Path(grid.spec.source)
    spec = dataclasses.asdict(grid.spec)
    del spec["source"]
    files = {"spec_file_sha256": sha256(source) if source.is_file() else None, "feeder_files": feeder_file_digests(grid)}
    digest = hashlib.sha256(json.dumps({**files, "spec": spec}, sort_keys=True).encode()).hexdigest()
    return {**files, "spec_digest": digest}


def frozen_header(cfg: Config, grid: RestorationGrid, count: int) -> dict:
    """Everything of the file but its scenarios."""
    opt = cfg.optimum
    return {"format": FORMAT, "format_version": FORMAT_VERSION,
            "versions": {d: version(d) for d in KEY_DISTRIBUTIONS},
            "feeder": {"spec": grid.spec.name, "coupling": grid.spec.coupling,
                       "der_rating": grid.spec.limits.der_rating, "weights": cfg.feeder.weights, **spec_digest(grid)},
            "optimum": {"model_version": OPTIMUM_MODEL_VERSION, "method": opt.method,
                        "max_enumeration_states": opt.max_enumeration_states, "milp": dataclasses.asdict(opt.milp)},
            "scenario_distribution": dataclasses.asdict(cfg.scenario), "split": cfg.scenarios.split,
            "seed": cfg.scenarios.seed, "count": count}


def frozen_name(cfg: Config, grid: RestorationGrid) -> str:
    """``ieee123_test_seed0_n100.json``; ``ieee13_fixed.json`` for the spec's one case."""
    if cfg.scenario.kind == "fixed":
        return f"{grid.spec.name}_fixed.json"
    s = cfg.scenarios
    return f"{grid.spec.name}_{s.split}_seed{s.seed}_n{s.count}.json"


def scenario_definition(grid: RestorationGrid, scenario: Scenario) -> dict:
    """``scenario`` by element name, every value explicit (the base case's too)."""
    behind = {far: b for b, (_, far) in enumerate(grid.breaker_sections)}
    if not scenario.faulted <= behind.keys():
        raise ValueError(f"scenario {scenario.name}: a faulted section lies behind no breaker")
    buses = {s: sorted(bus for bus, at in grid.section_of.items() if at == s) for s in scenario.faulted}
    loads = {s: [n for n, at in zip(grid.load_names, grid.load_section.tolist()) if at == s] for s in scenario.faulted}
    available = scenario.der_available or (1.0,) * len(grid.der_names)
    scale = scenario.load_scale or (1.0,) * len(grid.load_names)
    weights = scenario.weights or tuple(grid.base_load_weight.tolist())
    return {"der_available": dict(zip(grid.der_names, map(float, available))),
            "load_scale": dict(zip(grid.load_names, map(float, scale))),
            "load_weight": dict(zip(grid.load_names, map(float, weights))),
            "stuck_open": [grid.breaker_names[b] for b in sorted(scenario.stuck_open)],
            "faulted": [{"behind_breaker": grid.breaker_names[behind[s]], "buses": buses[s], "loads": loads[s]}
                        for s in sorted(scenario.faulted, key=lambda s: behind[s])]}


def optimum_record(summary: dict) -> dict:
    """A scenario's optimum as the file holds it (from :func:`marl_restore.optimum.solve_optimum`'s summary)."""
    solver = summary["method"] if summary["method"] == "enumeration" else summary.get("milp_solver")
    return {**{k: summary[k] for k in OPTIMUM_FIELDS}, "closed_breakers": list(summary["closed_breakers"]),
            "method": summary["method"], "solver": solver}
