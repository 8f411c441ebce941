"""Task registry: ``task=<name>`` runs one loop and writes its results.json."""

from __future__ import annotations

import importlib
import logging
import sys

from omegaconf import DictConfig

from ..config import typed
from ..errors import OUTPUT_ERRNOS, ConfigError, output_error
from ..results import write_results

log = logging.getLogger(__name__)


# task name -> its function in marl_restore.tasks.<name> (imported when the task runs: each loads only its layers)
TASKS = {"train": "train_task", "evaluate": "evaluate_task", "optimum": "optimum_task", "check": "check_task",
         "freeze": "freeze_task", "benchmark": "benchmark_task", "report": "report_task", "feeder_map": "feeder_map_task",
         "fetch_feeders": "fetch_task", "ui_links": "ui_links_task"}


def run_task(composed: DictConfig) -> dict:
    """The task of the composed Hydra config, which gets its typed, validated form."""
    cfg = typed(composed)
    if cfg.task not in TASKS:
        raise ConfigError(f"task: unknown task '{cfg.task}' (one of {sorted(TASKS)})")
    if cfg.task in ("train", "evaluate"):
        from ..tracking import check_store

        check_store(cfg)  # before any work, and before torch loads
    from .stop import Stopped

    try:
        results = getattr(importlib.import_module(f"marl_restore.tasks.{cfg.task}"), TASKS[cfg.task])(cfg)
    except Stopped as stop:
        print(f"{cfg.task}: stopped by {stop.name}{'; ' + stop.note if stop.note else ''}", file=sys.stderr, flush=True)
        sys.exit(128 + stop.signum)
    except OSError as exc:  # a full or read-only disk under the run directory: the user's, one line
        if exc.errno not in OUTPUT_ERRNOS:
            raise
        raise output_error(exc) from None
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
