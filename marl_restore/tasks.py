"""Task registry: ``task=<name>`` runs one loop and writes its results.json."""

from __future__ import annotations

import logging

from omegaconf import DictConfig

from .config import Config, typed
from .errors import ConfigError
from .results import write_results

log = logging.getLogger(__name__)


def _fetch_feeders(cfg: Config) -> dict:
    from .grid.feeders import FEEDER_DIRS, fetch, feeder_root

    root = fetch(feeder_root(cfg.feeders.root))
    log.info(f"feeders ready and verified in {root}")
    return {"task": "fetch_feeders", "root": str(root), "feeders": list(FEEDER_DIRS), "status": "complete"}


def _optimum(cfg: Config) -> dict:
    from .optimum import optimum_task

    return optimum_task(cfg)


def _train(cfg: Config) -> dict:
    from .tracking import check_store

    check_store(cfg)  # before any work, and before torch loads
    from .loops.train import train_task

    return train_task(cfg)


def _benchmark(cfg: Config) -> dict:
    from .loops.benchmark import benchmark_task

    return benchmark_task(cfg)


def _report(cfg: Config) -> dict:
    from .tracking.report import report_task

    return report_task(cfg)


def _evaluate(cfg: Config) -> dict:
    from .loops.evaluate import evaluate_task

    return evaluate_task(cfg)


def _check(cfg: Config) -> dict:
    from .loops.check import check_task

    return check_task(cfg)


def _feeder_map(cfg: Config) -> dict:
    from .viz.maps import feeder_map_task

    return feeder_map_task(cfg)


TASKS = {"fetch_feeders": _fetch_feeders, "optimum": _optimum, "train": _train, "report": _report,
         "feeder_map": _feeder_map, "benchmark": _benchmark,
         "check": _check, "evaluate": _evaluate}


def run_task(composed: DictConfig) -> dict:
    """The task of the composed Hydra config, which gets its typed, validated form."""
    cfg = typed(composed)
    if cfg.task not in TASKS:
        raise ConfigError(f"task: unknown task '{cfg.task}' (one of {sorted(TASKS)})")
    results = TASKS[cfg.task](cfg)
    path = write_results(results)
    log.info(f"results: {path}")
    return results


def objective(cfg: DictConfig, results: dict) -> float | None:
    """``results[train.objective]`` of a training run, the value a Hydra sweeper optimises; None otherwise."""
    key = cfg.train.get("objective")
    if not key or results.get("task") != "train":
        return None
    value = results.get(key)
    if value is None and key in results:  # e.g. episodes_to_converge of a run that did not converge
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        numeric = sorted(k for k, v in results.items() if isinstance(v, (int, float)) and not isinstance(v, bool))
        raise ConfigError(f"train.objective: '{key}' is not a number in results.json (one of {numeric})")
    return float(value)
