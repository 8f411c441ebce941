"""Links into the MLflow UI (3.x) over a store: per feeder (experiment), its training-runs view with the
evaluations' gaps in percent as columns, and a compare page per scenario set of its evaluations.

MLflow 3 opens an experiment in its GenAI view; ``#/experiments/<id>/runs?workflowType=machine_learning``
is the training-runs view. Its columns are browser state, except a shared view: the experiment tag
``mlflow.sharedViewState.<key>`` holds one (columns, sort) and ``viewStateShareKey=<key>`` opens it.
"""

from __future__ import annotations

import json
import urllib.parse

from mlflow.tracking import MlflowClient

VIEW_KEY = "marl_restore_gaps"
SHARED_VIEW_TAG = "mlflow.sharedViewState."
GAP_COLUMNS = ("mean_gap_pct", "p95_gap_pct", "rejected_pct")
GAPS_VIEW = {"selectedColumns": [*(f"metrics.`{m}`" for m in GAP_COLUMNS), "attributes.`Dataset`"],
             "orderByKey": "metrics.`mean_gap_pct`", "orderByAsc": True}  # sorted by a metric: not nested


def runs_link(base: str, experiment_id: str, view: bool = True) -> str:
    link = f"{base.rstrip('/')}/#/experiments/{experiment_id}/runs?workflowType=machine_learning"
    return f"{link}&viewStateShareKey={VIEW_KEY}" if view else link


def compare_link(base: str, experiment_id: str, run_ids: list[str]) -> str:
    query = urllib.parse.urlencode({"runs": json.dumps(run_ids, separators=(",", ":")),
                                    "experiments": json.dumps([experiment_id])})
    return f"{base.rstrip('/')}/#/compare-runs?{query}"


def scenario_sets(client: MlflowClient, experiment_id: str) -> dict[str, list]:
    """The experiment's finished evaluation runs by scenario set (their dataset input), best mean gap first."""
    runs = client.search_runs([experiment_id], filter_string="tags.task = 'evaluate' and attributes.status = 'FINISHED'",
                              order_by=["metrics.mean_gap_pct ASC"], max_results=1000)
    sets: dict[str, list] = {}
    for run in runs:
        inputs = run.inputs.dataset_inputs if run.inputs else []
        name = f"{inputs[0].dataset.name} ({inputs[0].dataset.digest})" if inputs else "unnamed scenario set"
        sets.setdefault(name, []).append(run)
    return sets


def ui_links(uri: str, base: str) -> list[dict]:
    """Per experiment holding runs: its runs link (the gaps view, written to the experiment) and a compare
    link per scenario set."""
    client = MlflowClient(tracking_uri=uri)
    out = []
    for experiment in client.search_experiments():
        if not client.search_runs([experiment.experiment_id], max_results=1):
            continue
        client.set_experiment_tag(experiment.experiment_id, SHARED_VIEW_TAG + VIEW_KEY, json.dumps(GAPS_VIEW))
        sets = scenario_sets(client, experiment.experiment_id)
        out.append({"experiment": experiment.name, "experiment_id": experiment.experiment_id,
                    "training_runs": runs_link(base, experiment.experiment_id, view=False),
                    "gaps": runs_link(base, experiment.experiment_id),
                    "compare": [{"scenario_set": name, "runs": [r.info.run_name for r in runs],
                                 "link": compare_link(base, experiment.experiment_id, [r.info.run_id for r in runs])}
                                for name, runs in sets.items()]})
    return out
