"""task=evaluate in MLflow: one run per evaluation, in the feeder's experiment beside the training runs.

The run holds the aggregates of results.json as metrics (step 0), the evaluation's own settings as
params (policy, its execution recipe, the scenario distribution, split, count and seed, the optimum's options),
and ``scenarios.csv`` and ``gap_distribution.png`` as artifacts. A learned policy's
run is linked to its training run: tag ``trained_run_id`` always, and MLflow's parent link
(``mlflow.parentRunId``: the UI nests it under the training run) when this store holds that run.
``task=report`` leaves these runs out (tag ``task=evaluate``). Store failures are the training
tracker's: retried, then a local fallback store in the run directory.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ..config import Config, ExecutionConfig, sections
from ..policies.recipe import label
from .store import Tracker, flat_params, store_calls, tracking_uri

METRICS = ("mean_gap", "median_gap", "p95_gap", "worst_gap", "within_1pct", "violations", "rejected",
           "rejected_share", "solution_seconds_mean", "decision_seconds_mean", "optimum_seconds_mean", "scenarios")
EVALUATION_KEYS = tuple(k for k in sections("evaluate") if k not in ("task", "experiment_name", "feeders", "tracking"))


def evaluation_params(cfg: Config) -> dict[str, str]:
    """The config keys an evaluation depends on, flattened."""
    return flat_params({k: v for k, v in dataclasses.asdict(cfg).items() if k in EVALUATION_KEYS})


def _parent_in_store(uri: str, run_id: str, timeout: float) -> bool:
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    try:
        with store_calls(timeout):
            return MlflowClient(tracking_uri=uri).get_run(run_id).info.lifecycle_stage == "active"
    except MlflowException:
        return False


def log_evaluation(cfg: Config, results: dict, directory: Path, feeder: str) -> dict:
    """The evaluation run; its id, store and, when the store failed, the fallback."""
    tags = {"task": "evaluate", "policy_kind": results["policy_kind"], "split": results["split"],
            "status": results["status"]}
    trained = results.get("trained_run_id")
    if trained:
        tags["trained_run_id"] = trained
        if _parent_in_store(tracking_uri(cfg), trained, cfg.tracking.timeout):
            tags["mlflow.parentRunId"] = trained
    recipe = results.get("execution")
    name = f"evaluate {results['policy_kind']}" + (f" {label(ExecutionConfig(**recipe))}" if recipe else "")
    with Tracker(cfg, experiment=feeder, run_name=name, tags=tags, directory=directory,
                 params=evaluation_params(cfg)) as tracker:
        tracker.log({f"evaluate/{k}": results[k] for k in METRICS}, step=0)
        for file in ("scenarios.csv", "gap_distribution.png"):
            tracker.artifact(directory / file)
    out = {"mlflow_run_id": tracker.run_id, "tracking_uri": tracker.uri}
    if tracker.fallback:
        out["tracking_fallback"] = tracker.fallback
    return out
