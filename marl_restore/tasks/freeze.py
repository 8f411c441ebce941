"""``task=freeze``: a feeder's held-out scenarios with their optima, frozen into one versioned JSON file
that any method can be scored against (``task=evaluate evaluate.frozen=FILE``; :mod:`.frozen` holds the
format and its checks).

    python -m marl_restore task=freeze feeder=ieee123 scenario=random scenarios.split=test scenarios.count=100

The scenarios are drawn and their optima solved (or read from the optimum cache) exactly as task=evaluate
draws and solves them (:func:`marl_restore.tasks.evaluate.held_out`, ``optimum.*`` as there); the file,
``<feeder>_<split>_seed<seed>_n<count>.json`` (``<feeder>_fixed.json`` under ``scenario=fixed``), goes to
the run directory beside results.json.
"""

from __future__ import annotations

import json
import logging
import os
from collections import Counter
from pathlib import Path

from ..config import Config
from ..errors import ConfigError
from ..grid import RestorationGrid
from ..grid.scenario import Scenario
from ..results import run_dir
from .evaluate import held_out
from .frozen import MAX_FROZEN_BYTES, frozen_header, frozen_name, optimum_record, scenario_definition

log = logging.getLogger(__name__)


def freeze_task(cfg: Config) -> dict:
    grid = RestorationGrid.from_config(cfg)
    indices, scenario_at, optima = held_out(cfg, grid)
    entries = []
    for index in indices:
        scenario = scenario_at(index)
        grid.set_scenario(scenario)
        optimum = optima()
        grid.set_scenario(scenario)
        entries.append({"name": scenario.name, "definition": scenario_definition(grid, scenario),
                        "optimum": optimum_record(optimum)})
        log.info(f"{scenario.name}: {optimum['status']} {optimum['optimum_weighted']:.2f} weighted "
                 f"(bound {optimum['upper_bound_weighted']:.2f}{', cached' if optimum.get('cached') else ''})")
    grid.set_scenario(Scenario())
    header = frozen_header(cfg, grid, len(entries))
    path = write_frozen({**header, "scenarios": entries}, run_dir() / frozen_name(cfg, grid))
    statuses = dict(Counter(e["optimum"]["status"] for e in entries))
    log.info(f"{len(entries)} {cfg.scenarios.split} scenario(s) of {grid.spec.name} frozen ({statuses}): {path}")
    return {"task": "freeze", "feeder": grid.spec.name, "file": str(path), "scenarios": len(entries),
            "scenario_kind": cfg.scenario.kind, "split": cfg.scenarios.split, "seed": cfg.scenarios.seed,
            "statuses": statuses, "spec_digest": header["feeder"]["spec_digest"],
            "optimum_model_version": header["optimum"]["model_version"], "status": "complete"}


def write_frozen(data: dict, path: Path) -> Path:
    """Atomic (a temporary file, then os.replace); refused above what a reader reads."""
    text = json.dumps(data, indent=1) + "\n"
    size = len(text.encode())
    if size > MAX_FROZEN_BYTES:
        raise ConfigError(f"scenarios.count: {data['count']} scenarios make a {size >> 20} MB file, above the "
                          f"{MAX_FROZEN_BYTES >> 20} MB evaluate.frozen reads; freeze fewer (the optima are cached)")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
