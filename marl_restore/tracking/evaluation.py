"""task=evaluate in MLflow: one run per evaluation, in the feeder's experiment beside the training runs.

The run holds the aggregates of results.json as metrics (step 0), the evaluation's own settings as
params (policy, its execution recipe, the scenario distribution, split, count and seed, the optimum's
options), and ``scenarios.csv`` and ``gap_distribution.png`` as artifacts. A learned policy's run is
linked to its training run: tag ``trained_run_id`` always, and MLflow's parent link
(``mlflow.parentRunId``: the UI nests it under the training run) when this store holds that run.
``task=report`` keeps these runs out of Table I (tag ``task=evaluate``) and reads its baselines and
standings from them (:func:`evaluation_runs`). Store failures are the training tracker's: retried,
then a local fallback store in the run directory.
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
    if recipe:
        tags["execution"] = label(ExecutionConfig(**recipe))
    name = f"evaluate {results['policy_kind']}" + (f" {tags['execution']}" if recipe else "")
    with Tracker(cfg, experiment=feeder, run_name=name, tags=tags, directory=directory,
                 params=evaluation_params(cfg)) as tracker:
        tracker.log({f"evaluate/{k}": results[k] for k in METRICS}, step=0)
        for file in ("scenarios.csv", "gap_distribution.png"):
            tracker.artifact(directory / file)
    out = {"mlflow_run_id": tracker.run_id, "tracking_uri": tracker.uri}
    if tracker.fallback:
        out["tracking_fallback"] = tracker.fallback
    return out


@dataclasses.dataclass
class EvaluationRecord:
    """One FINISHED task=evaluate run as the report reads it back: its logged metrics (``evaluate/``
    prefix removed), params and tags."""

    run_id: str
    feeder: str
    start_time: int
    metrics: dict[str, float]
    params: dict[str, str]
    tags: dict[str, str]

    @property
    def policy(self) -> str:
        """``policy=`` as given: a baseline's name, or where the learned policy came from."""
        return self.params.get("policy", "")

    @property
    def learned(self) -> bool:
        return self.tags.get("policy_kind") == "learned"

    @property
    def identity(self) -> tuple[str, str]:
        """The policy evaluated: a learned one by its training run (however it was named) and execution
        recipe (tag ``execution``), a baseline by name."""
        if self.learned:
            return self.tags.get("trained_run_id") or self.policy, self.tags.get("execution", "")
        return self.policy, ""

    @property
    def scenario_kind(self) -> str:
        return self.params.get("scenario.kind", "")

    def feeder_settings(self) -> dict[str, str]:
        return {k: v for k, v in self.params.items() if k in FEEDER_SETTINGS}


# the feeder params that change a case (a training run logs them too): a baseline counts for a case only with the same
FEEDER_SETTINGS = ("feeder.spec", "feeder.coupling", "feeder.der_rating", "feeder.weights")


def evaluation_runs(client, feeders: list[str]) -> list[EvaluationRecord]:
    """Every FINISHED task=evaluate run in the feeders' experiments, oldest first."""
    out = []
    for feeder in feeders:
        experiment = client.get_experiment_by_name(feeder)
        if experiment is None:
            continue
        for run in client.search_runs([experiment.experiment_id], "attributes.status = 'FINISHED' and "
                                      "tags.task = 'evaluate'", max_results=50000):
            metrics = {k.removeprefix("evaluate/"): v for k, v in run.data.metrics.items() if k.startswith("evaluate/")}
            out.append(EvaluationRecord(run.info.run_id, feeder, run.info.start_time, metrics, dict(run.data.params),
                                        dict(run.data.tags)))
    return sorted(out, key=lambda r: (r.start_time, r.run_id))


def same_case(evaluation: EvaluationRecord, params: dict[str, str]) -> bool:
    """Whether an evaluation ran on the feeder settings of a training run's logged ``params``."""
    return all(params.get(k, v) == v for k, v in evaluation.feeder_settings().items())


def scenario_rows(client, run_id: str, folder: Path) -> list[dict] | None:
    """The evaluation's logged scenarios.csv (one row per scenario, as text); None when it has none."""
    import csv

    try:
        path = Path(client.download_artifacts(run_id, "scenarios.csv", str(folder / run_id)))
        with path.open(newline="") as f:
            return list(csv.DictReader(f))
    except Exception:  # MLflow raises several types for an absent artifact; an unreadable file counts as absent
        return None
