"""Evaluation runs as the MLflow UI shows them: named by policy and execution recipe, timed, gaps in
percent, the scenario set as a dataset input, a learned policy's results on its logged model; the UI links.
Real sqlite stores in tmp_path, a real greedy evaluation on IEEE13 (real OpenDSS)."""

import csv
import dataclasses
import os
import time

import pytest
from mlflow.tracking import MlflowClient

from marl_restore.config import compose
from marl_restore.tasks.evaluate import evaluate_task
from marl_restore.tasks.ui_links import ui_links_task
from marl_restore.tracking import Tracker
from marl_restore.tracking.evaluation import log_evaluation
from marl_restore.tracking.links import SHARED_VIEW_TAG, VIEW_KEY


def training_run(cfg, folder):
    """A training run as tasks/train.py logs it: named by the experiment, the config's params, a logged model."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.yaml").write_text(f"experiment_name: {cfg.experiment_name}\nseed: {cfg.seed}\n")
    (folder / "policy").mkdir(exist_ok=True)
    (folder / "policy" / "agent_0.pt").write_bytes(b"weights")
    with Tracker(cfg, "ieee13", cfg.experiment_name, {"status": "complete"}, directory=folder) as tracker:
        tracker.log_model([(folder / "config.yaml", None), (folder / "policy", "policy")])
        tracker.log({"final/optimality_gap": 0.05}, step=12)
    return tracker.run_id


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A store with one training run and a real greedy evaluation of two IEEE13 test scenarios."""
    folder = tmp_path_factory.mktemp("store")
    uri = f"sqlite:///{folder}/mlflow.db"
    train_cfg = compose(["+experiment=ieee13_scenarios", "env.communication=none", "agent.algorithm=iql", "train.refusals=true", f"tracking.uri={uri}"])
    trained = training_run(train_cfg, folder / "train")
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        greedy = evaluate_task(compose(["scenario=random", "policy=greedy", "scenarios.count=2", f"tracking.uri={uri}"]))
    finally:
        os.chdir(cwd)
    return {"folder": folder, "uri": uri, "trained": trained, "greedy": greedy}


def learned_evaluation(store, directory, **recipe):
    """The greedy evaluation's figures logged as a learned one of the store's training run."""
    cfg = compose(["scenario=random", f"policy=runs:/{store['trained']}", "scenarios.count=2",
                   f"tracking.uri={store['uri']}"])
    results = {**store["greedy"], "policy": f"runs:/{store['trained']}", "policy_kind": "learned",
               "trained_run_id": store["trained"], **recipe}
    directory.mkdir(parents=True, exist_ok=True)
    return log_evaluation(cfg, results, directory, "ieee13")


def test_a_baseline_evaluation_names_itself_and_shows_its_gaps_in_percent(store):
    client = MlflowClient(tracking_uri=store["uri"])
    run = client.get_run(store["greedy"]["mlflow_run_id"])
    assert run.info.run_name == "greedy" and run.data.tags["policy_label"] == "baseline: greedy"
    assert run.data.params["policy"] == "greedy" and "mlflow.parentRunId" not in run.data.tags
    gap = store["greedy"]["mean_gap"]
    assert run.data.metrics["mean_gap_pct"] == round(100 * gap, 2) and run.data.metrics["evaluate/mean_gap"] == gap
    assert run.data.metrics["rejected_pct"] == round(100 * store["greedy"]["rejected_share"], 2)
    (dataset,) = run.inputs.dataset_inputs
    assert dataset.dataset.name == "ieee13-test-s0-n2" and len(dataset.dataset.digest) == 10
    assert {t.key: t.value for t in dataset.tags}["mlflow.data.context"] == "evaluation"


def test_a_learned_evaluation_is_named_by_its_training_run_and_recipe_and_linked_to_its_model(store, tmp_path):
    out = learned_evaluation(store, tmp_path / "turns", turns=True, fill="greedy_local_priority")
    client = MlflowClient(tracking_uri=store["uri"])
    run = client.get_run(out["mlflow_run_id"])
    trained = store["trained"]
    assert run.info.run_name == out["run_name"] == "ieee13_scenarios s0 · turns · fill priority"
    assert run.data.tags["policy_label"] == (f"learned: ieee13_scenarios, seed 0 (run {trained[:8]}), turns, "
                                             "fill priority")
    assert run.data.params["policy"] == f"runs:/{trained}" and run.data.tags["mlflow.parentRunId"] == trained
    (model_output,) = client.get_run(trained).outputs.model_outputs
    assert [m.model_id for m in run.inputs.model_inputs] == [model_output.model_id]
    model = client.get_logged_model(model_output.model_id)
    linked = {m.key: m for m in model.metrics if m.run_id == run.info.run_id}
    assert set(linked) == {"mean_gap_pct", "p95_gap_pct", "rejected_pct"}
    assert linked["mean_gap_pct"].value == round(100 * store["greedy"]["mean_gap"], 2)
    greedy_set = client.get_run(store["greedy"]["mlflow_run_id"]).inputs.dataset_inputs[0].dataset
    assert linked["mean_gap_pct"].dataset_digest == greedy_set.digest  # the same scenarios, the same set
    assert run.inputs.dataset_inputs[0].dataset.digest == greedy_set.digest


def test_a_learned_evaluation_records_the_env_and_recipe_it_ran_with_not_the_commands(store, tmp_path):
    """The command's env defaults (paper observation, no communication) are not what a learned policy ran on."""
    ran_env = dataclasses.asdict(compose(["+experiment=ieee13_scenarios"]).env)  # local, island, budget screen
    recipe = {"turns": True, "fill": "greedy_local_priority", "phase_screen": False}
    out = learned_evaluation(store, tmp_path / "ran", env=ran_env, execution=recipe)
    client = MlflowClient(tracking_uri=store["uri"])
    params = client.get_run(out["mlflow_run_id"]).data.params
    assert {k: v for k, v in params.items() if k.startswith("env.")} == {f"env.{k}": str(v) for k, v in ran_env.items()}
    assert (params["env.observation"], params["env.communication"], params["env.mask_check"]) == ("local", "island", "budget")
    assert {k: v for k, v in params.items() if k.startswith("execution.")} == {
        "execution.turns": "True", "execution.fill": "greedy_local_priority", "execution.phase_screen": "False"}
    baseline = client.get_run(store["greedy"]["mlflow_run_id"]).data.params  # a baseline: the command's own
    assert baseline["env.observation"] == "paper" and baseline["execution.turns"] == "None"


def test_an_evaluation_run_spans_its_job(store, tmp_path):
    """Start: when Hydra saved the job's config (.hydra/config.yaml); end: when the run ended."""
    directory = tmp_path / "job"
    (directory / ".hydra").mkdir(parents=True)
    (directory / ".hydra" / "config.yaml").write_text("task: evaluate\n")
    started = time.time() - 42
    os.utime(directory / ".hydra" / "config.yaml", (started, started))
    out = learned_evaluation(store, directory, phase_screen=True)
    info = MlflowClient(tracking_uri=store["uri"]).get_run(out["mlflow_run_id"]).info
    assert info.start_time == int(started * 1000) and 42 <= (info.end_time - info.start_time) / 1000 < 60
    assert out["run_name"] == "ieee13_scenarios s0 · phase screen"


def test_scenarios_csv_leads_with_scenario_gap_in_percent_and_status(store):
    rows = list(csv.DictReader((store["folder"] / "scenarios.csv").open()))
    assert list(rows[0])[:3] == ["scenario", "gap_pct", "optimum_status"] and len(rows) == 2
    for row, result in zip(rows, store["greedy"]["per_scenario"]):
        assert row["scenario"] == result["scenario"] and row["optimum_status"] == result["optimum_status"]
        assert float(row["gap_pct"]) == round(100 * result["gap"], 2)
        assert row["restored_weighted"] == str(round(result["restored_weighted"], 3))


def test_ui_links_open_the_training_runs_and_compare_a_scenario_set(store, tmp_path, capsys):
    out = ui_links_task(compose(["task=ui_links", f"tracking.uri={store['uri']}", "ui.url=http://127.0.0.1:5999"]))
    client = MlflowClient(tracking_uri=store["uri"])
    experiment = client.get_experiment_by_name("ieee13")
    exp_id = experiment.experiment_id
    (links,) = out["experiments"]
    assert links["training_runs"] == f"http://127.0.0.1:5999/#/experiments/{exp_id}/runs?workflowType=machine_learning"
    assert links["gaps"] == f"{links['training_runs']}&viewStateShareKey={VIEW_KEY}"
    assert "metrics.`mean_gap_pct`" in experiment.tags[SHARED_VIEW_TAG + VIEW_KEY]
    evaluations = client.search_runs([exp_id], filter_string="tags.task = 'evaluate'")
    (compare,) = links["compare"]  # every evaluation here ran on the same two test scenarios
    assert compare["scenario_set"].startswith("ieee13-test-s0-n2 (") and len(compare["runs"]) == len(evaluations)
    assert all(r.info.run_id in compare["link"] for r in evaluations) and "#/compare-runs?runs=" in compare["link"]
    printed = capsys.readouterr().out
    assert links["training_runs"] in printed and compare["link"] in printed


def test_two_training_runs_of_one_name_and_seed_are_told_apart(store, tmp_path):
    """(Last: the store then holds two namesakes.)"""
    cfg = compose(["+experiment=ieee13_scenarios", "env.communication=none", "agent.algorithm=iql", "train.refusals=true", f"tracking.uri={store['uri']}"])
    other = training_run(cfg, tmp_path / "again")
    out = learned_evaluation({**store, "trained": other}, tmp_path / "eval")
    assert out["run_name"] == f"ieee13_scenarios s0 #{other[:6]}"
