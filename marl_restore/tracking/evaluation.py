"""task=evaluate in MLflow: one run per evaluation, in the feeder's experiment beside the training runs.

The run is named by the policy and its execution recipe (:mod:`.naming`: ``ieee123_scenarios s0 ·
turns``, tag ``policy_label``, param ``policy`` as ``runs:/ID`` or the baseline's name) and spans the
job (start and end times). It holds the aggregates of results.json as metrics (step 0), the headline
ones also in percent and rounded (``mean_gap_pct``, ``p95_gap_pct``, ``rejected_pct``), the
evaluation's own settings as params (fill, turns, the scenario distribution, split, count and seed,
the optimum's options), the scenario set as a dataset input (name ``<feeder>-<split>-s<seed>-n<count>``,
digest of the set: the runs table's Dataset column), and ``scenarios.csv`` and
``gap_distribution.png`` as artifacts. A learned policy's run is linked to its training run: tag
``trained_run_id`` always, and MLflow's parent link (``mlflow.parentRunId``: the UI nests it under the
training run) when this store holds that run; its percent metrics are also the training run's logged
model's (the model's page lists them, with the dataset) and the model is the run's input.
``task=report`` keeps these runs out of Table I (tag ``task=evaluate``) and reads its baselines and
standings from them (:func:`evaluation_runs`). Store failures are the training tracker's: retried,
then a local fallback store in the run directory.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

from mlflow.entities import LoggedModelInput

from ..config import Config, ExecutionConfig, sections
from ..policies.recipe import label
from .naming import PolicyIdentity, baseline_identity, policy_identity
from .store import Tracker, flat_params, store_calls, tracking_uri

METRICS = ("mean_gap", "median_gap", "p95_gap", "worst_gap", "within_1pct", "violations", "rejected",
           "rejected_share", "solution_seconds_mean", "decision_seconds_mean", "optimum_seconds_mean", "scenarios")
PERCENT = {"mean_gap_pct": "mean_gap", "p95_gap_pct": "p95_gap", "rejected_pct": "rejected_share"}  # as the README reads
EVALUATION_KEYS = tuple(k for k in sections("evaluate") if k not in ("task", "experiment_name", "feeders", "tracking"))
DATASET_CONTEXT = "evaluation"


def evaluation_params(cfg: Config, policy: str | None = None, results: dict | None = None) -> dict[str, str]:
    """The config keys an evaluation depends on, flattened; ``policy`` as given (a reference, not a path). A
    learned policy's ``env.*`` and ``execution.*`` are what it ran with (results.json's ``env``, its training
    run's, and ``execution``, the resolved recipe), not the command's defaults."""
    data = {k: v for k, v in dataclasses.asdict(cfg).items() if k in EVALUATION_KEYS}
    ran = {k: (results or {}).get(k) for k in ("env", "execution")}
    data |= {k: v for k, v in ran.items() if k in data and v}
    return flat_params(data | ({"policy": policy} if policy is not None else {}))


def percent(results: dict) -> dict[str, float]:
    """The headline aggregates in percent, to 0.01 %."""
    return {key: round(100 * float(results[share]), 2) for key, share in PERCENT.items()}


def scenario_set(cfg: Config, results: dict, feeder: str):
    """The scenarios the evaluation ran on, as an MLflow dataset input: named by feeder, split, seed and
    count (``fixed``: the spec's one case), its digest over the feeder, the scenario distribution, the
    split, the seed and the scenario names; the rows are each scenario's optimum."""
    import pandas as pd
    import mlflow.data
    from mlflow.data.code_dataset_source import CodeDatasetSource
    from mlflow.entities import DatasetInput, InputTag

    rows = results["per_scenario"]
    names = [r["scenario"] for r in rows]
    kind = cfg.scenario.kind
    split, seed = results.get("split", cfg.scenarios.split), results.get("seed", cfg.scenarios.seed)
    name = f"{feeder}-fixed" if kind == "fixed" else f"{feeder}-{split}-s{seed}-n{len(rows)}"
    spec = {"feeder": feeder, "scenario": dataclasses.asdict(cfg.scenario), "split": split, "seed": seed,
            "scenarios": names}
    digest = hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:10]
    frame = pd.DataFrame({"scenario": names, "optimum_weighted": [r["optimum_weighted"] for r in rows],
                          "optimum_status": [r["optimum_status"] for r in rows]})
    source = CodeDatasetSource({"feeder": feeder, "scenario": kind, "split": str(split), "seed": str(seed),
                                "count": str(len(rows))})
    dataset = mlflow.data.from_pandas(frame, source=source, name=name, digest=digest)
    return DatasetInput(dataset._to_mlflow_entity(), tags=[InputTag("mlflow.data.context", DATASET_CONTEXT)])


def _identity(cfg: Config, results: dict) -> PolicyIdentity:
    from mlflow.tracking import MlflowClient

    try:
        with store_calls(cfg.tracking.timeout):
            return policy_identity(MlflowClient(tracking_uri=tracking_uri(cfg)), cfg, results)
    except Exception:  # a store that fails here: the policy named from results.json alone; logging retries
        if results["policy_kind"] != "learned":
            return baseline_identity(results)
        trained = results.get("trained_run_id")
        return PolicyIdentity(f"runs:/{trained}" if trained else "learned", "learned", "learned", trained)


def log_evaluation(cfg: Config, results: dict, directory: Path, feeder: str) -> dict:
    """The evaluation run; its id, store and, when the store failed, the fallback."""
    identity = _identity(cfg, results)
    tags = {"task": "evaluate", "policy_kind": results["policy_kind"], "policy_label": identity.label,
            "split": results["split"], "status": results["status"]}
    trained = identity.trained_run_id
    if trained:
        tags["trained_run_id"] = trained
        if identity.trained_in_store:
            tags["mlflow.parentRunId"] = trained
    recipe = results.get("execution")
    if recipe:
        tags["execution"] = label(ExecutionConfig(**recipe), results.get("communication") or "none")
    dataset = scenario_set(cfg, results, feeder)
    with Tracker(cfg, experiment=feeder, run_name=identity.run_name, tags=tags, directory=directory,
                 params=evaluation_params(cfg, identity.reference, results)) as tracker:
        tracker.log_inputs([dataset], [LoggedModelInput(identity.model_id)] if identity.model_id else [])
        tracker.log({f"evaluate/{k}": results[k] for k in METRICS}, step=0)
        tracker.log(percent(results), step=0, model_id=identity.model_id, dataset=dataset)  # the model's page lists them
        for file in ("scenarios.csv", "gap_distribution.png"):
            tracker.artifact(directory / file)
    out = {"mlflow_run_id": tracker.run_id, "tracking_uri": tracker.uri, "run_name": identity.run_name}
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
