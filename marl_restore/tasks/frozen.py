"""A frozen benchmark: a feeder's held-out scenarios and their optima in one versioned JSON file, written by
``task=freeze`` (:mod:`.freeze`) and scored against by ``task=evaluate evaluate.frozen=FILE``, with any
policy or, ``policy=plans evaluate.plans=FILE``, an external method's switching sequences.

The file (``format`` :data:`FORMAT`, ``format_version`` :data:`FORMAT_VERSION`) holds ``feeder`` (the spec's
name, coupling, DER rating and weights, the spec file's and the feeder files' SHA-256 and ``spec_digest``
over them and the parsed spec), ``optimum`` (``model_version``: OPTIMUM_MODEL_VERSION, the method and MILP
options), ``scenario_distribution`` (the ``scenario`` section), ``split``, ``seed``, ``count`` and
``scenarios``: per scenario its ``name``, its ``definition`` by element name (each DER's available
fraction, each load's demand scale and weight, the stuck-open breakers, each faulted section as the
breaker it lies behind, its buses and its loads) and its ``optimum`` (status ``optimal`` or ``bounded``, the weighted
value, the upper bound, the state as closed breaker names, method and solver).

A reader refuses, with one ConfigError line naming the file and the key, a file of another format or
version, another optimum model version, another feeder or spec digest, a scenario that is not what the
sampler draws for the file's distribution, split, seed and index (the file and the code's draws must be
the same set), and an optimum whose state does not hold up in one fresh OpenDSS solve
(:func:`marl_restore.optimum.evidence.entry_problem`, as for a cache entry). Scores are taken against the
evaluation's own optima (solved, or read from the reader's signed cache), never the file's claim: a file
whose `optimal` value differs from a proven one is refused (:meth:`FrozenSet.confirmed`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path

from ..config import Config, ScenarioConfig, ScenariosConfig, merged
from ..env import sampler
from ..errors import ConfigError
from ..grid import RestorationGrid
from ..grid.feeders import sha256
from ..grid.scenario import Scenario, draw_scenario
from ..optimum import feeder_file_digests
from ..optimum.cache import KEY_DISTRIBUTIONS, OPTIMUM_MODEL_VERSION
from ..optimum.evidence import entry_problem
from .check import load_user_json, parse_states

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


@dataclass
class FrozenSet:
    """A read and checked frozen file: the evaluation's config (the file's scenario set), its scenarios
    and, by scenario name, their optima as task=evaluate's rows read them."""

    path: Path
    cfg: Config
    scenarios: list[Scenario]
    optima: dict[str, dict]
    grid: RestorationGrid

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.scenarios]

    def confirmed(self, solved: dict) -> dict:
        """``solved``, this run's own optimum of the grid's active scenario (solved, or read from the reader's
        signed cache), once the file's claim agrees with it: a file that calls a state optimal can be edited
        (feasible, every figure made to agree, yet worse), so a proof is never taken from it. Both
        ``optimal`` and of other values: a ConfigError naming the file and the scenario."""
        name, claim = self.grid.scenario.name, self.optima[self.grid.scenario.name]
        if claim["status"] == solved.get("status") == "optimal" and \
                abs(claim["optimum_weighted"] - solved["optimum_weighted"]) > 1e-6 * max(1.0, solved["optimum_weighted"]):
            raise ConfigError(f"{self.path}: scenario {name}: the file's optimal {claim['optimum_weighted']:.6g} "
                              f"weighted is not this code's proven optimum {solved['optimum_weighted']:.6g} "
                              "(freeze the set again)")
        return solved


def read_frozen(path: str, grid: RestorationGrid, cfg: Config) -> FrozenSet:
    """The frozen file at ``path`` for ``grid`` (module docstring: what is checked); ``cfg`` with its
    ``scenario`` and ``scenarios`` sections replaced by the file's."""
    file = Path(path)
    data = load_user_json(path, "evaluate.frozen", MAX_FROZEN_BYTES)
    _check_header(data, file, grid)
    where = str(file)
    distribution = merged(ScenarioConfig, f"{file}: scenario_distribution.", _get(data, "scenario_distribution", where))
    held_out = merged(ScenariosConfig, f"{file}: ", {k: _get(data, k, where) for k in ("split", "seed", "count")})
    cfg = dataclasses.replace(cfg, scenario=distribution, scenarios=held_out)
    entries = _get(data, "scenarios", where)
    expected = 1 if distribution.kind == "fixed" else held_out.count
    if not isinstance(entries, list) or len(entries) != expected:
        raise ConfigError(f"{file}: scenarios: expected a list of {expected} (count), got "
                          f"{len(entries) if isinstance(entries, list) else type(entries).__name__}")
    draws = sampler(cfg, held_out.split, held_out.seed)
    scenarios, optima = [], {}
    for i, entry in enumerate(entries):
        drawn = Scenario() if draws is None else draw_scenario(grid, draws, i)
        grid.set_scenario(drawn)
        problem = _difference({k: entry.get(k) for k in ("name", "definition")} if isinstance(entry, dict) else entry,
                              {"name": drawn.name, "definition": scenario_definition(grid, drawn)}, f"scenarios[{i}]")
        if problem:
            raise ConfigError(f"{file}: {problem}: not what the sampler draws for scenario {i} of split "
                              f"{held_out.split}, seed {held_out.seed} (a frozen set must be the sampler's; freeze again)")
        scenarios.append(drawn)
        optima[drawn.name] = _believed(_get(entry, "optimum", f"{file}: scenarios[{i}]"), grid,
                                       f"{file}: scenarios[{i}].optimum")
    grid.set_scenario(Scenario())
    return FrozenSet(file, cfg, scenarios, optima, grid)


def _get(data, key: str, where: str):
    if not isinstance(data, dict) or key not in data:
        raise ConfigError(f"{where}: no key '{key}'" if isinstance(data, dict) else f"{where}: expected a mapping")
    return data[key]


def _same(a, b) -> bool:
    return type(a) is type(b) and a == b


def _check_header(data, file: Path, grid: RestorationGrid) -> None:
    """Format, version, optimum model version, feeder and spec digest: one line for the first that differs."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ConfigError(f"{file}: format {found!r} is not {FORMAT!r} (the file task=freeze writes)")
    if not _same(data.get("format_version"), FORMAT_VERSION):
        raise ConfigError(f"{file}: format_version {data.get('format_version')!r}, this code reads version "
                          f"{FORMAT_VERSION} (freeze the set again with task=freeze)")
    model = _get(_get(data, "optimum", str(file)), "model_version", f"{file}: optimum")
    if not _same(model, OPTIMUM_MODEL_VERSION):
        raise ConfigError(f"{file}: optimum.model_version {model!r}, this code's is {OPTIMUM_MODEL_VERSION}: its optima "
                          "come from another engine or MILP (freeze the set again)")
    feeder = _get(data, "feeder", str(file))
    name = _get(feeder, "spec", f"{file}: feeder")
    if name != grid.spec.name:
        raise ConfigError(f"{file}: feeder.spec {name!r}, this run's feeder is {grid.spec.name!r}")
    theirs, ours = _get(feeder, "spec_digest", f"{file}: feeder"), spec_digest(grid)["spec_digest"]
    if theirs != ours:
        raise ConfigError(f"{file}: feeder.spec_digest {str(theirs)[:12]}... is not this case's {ours[:12]}... "
                          f"({grid.spec.name}, coupling {grid.spec.coupling}, der_rating {grid.spec.limits.der_rating}; "
                          f"the file's: {feeder.get('coupling')}, {feeder.get('der_rating')}, weights "
                          f"{feeder.get('weights')}): the spec, its feeder files or a feeder.* setting differ")


def _difference(got, want, path: str) -> str | None:
    """Where ``got`` (the file's) first differs from ``want`` (the draw's), or None: mappings key by key,
    lists item by item, the rest equal and of one type."""
    if isinstance(want, dict):
        if not isinstance(got, dict):
            return f"{path}: expected a mapping, got {type(got).__name__}"
        for key in [*want, *(k for k in got if k not in want)]:
            if key not in got or key not in want:
                return f"{path}.{key}: {'missing' if key not in got else 'not in the draw'}"
            found = _difference(got[key], want[key], f"{path}.{key}")
            if found:
                return found
        return None
    if isinstance(want, list):
        if not isinstance(got, list) or len(got) != len(want):
            return f"{path}: {len(got) if isinstance(got, list) else repr(got)[:40]} in the file, {len(want)} entries drawn"
        return next(filter(None, (_difference(g, w, f"{path}[{i}]") for i, (g, w) in enumerate(zip(got, want)))), None)
    return None if _same(got, want) else f"{path}: {got!r} in the file, {want!r} drawn"


def _believed(record, grid: RestorationGrid, where: str) -> dict:
    """A scenario's optimum (the grid on its scenario) as ``ScenarioOptima`` gives one, once its state
    holds up in a fresh OpenDSS solve."""
    entry = {k: _get(record, k, where) for k in (*OPTIMUM_FIELDS, "closed_breakers")}
    closed, index = entry.pop("closed_breakers"), set(grid.breaker_names)
    if not isinstance(closed, list) or not all(isinstance(b, str) and b in index for b in closed):
        raise ConfigError(f"{where}.closed_breakers: expected a list of the case's breaker names, got {str(closed)[:80]}")
    entry.update(feasible=entry["status"] != "infeasible",
                 optimum_state=[int(b in set(closed)) for b in grid.breaker_names])
    problem, _ = entry_problem(grid, entry)
    if problem:
        raise ConfigError(f"{where}: {problem}")
    return {**entry, "cached": True}


def read_plans(path: str, breakers: list[str], names: list[str]) -> dict[str, list[tuple[int, ...]]]:
    """An external method's switching sequences: a JSON mapping of every frozen scenario's name to its
    list of breaker states (as task=check's plans, at most as many; an empty list switches nothing)."""
    file = Path(path)
    data = load_user_json(path, "evaluate.plans", MAX_FROZEN_BYTES)
    if not isinstance(data, dict):
        raise ConfigError(f"{file}: expected a mapping of scenario name to its list of breaker states")
    missing = [n for n in names if n not in data]
    if missing:
        raise ConfigError(f"{file}: no sequence for scenario '{missing[0]}' ({len(missing)} of the frozen set's "
                          f"{len(names)} missing)")
    extra = sorted(set(data) - set(names))
    if extra:
        raise ConfigError(f"{file}: scenario '{extra[0]}' is not in the frozen set ({names[0]} to {names[-1]})")
    return {n: parse_states(data[n], breakers, f"{file}: {n}", empty=True) for n in names}
