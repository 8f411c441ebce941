"""Hydra sweeps with the `sweeps` extra: real launcher and sweeper plugins, real training, one sqlite store."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from marl_restore.errors import ConfigError
from marl_restore.tasks import objective

SHORT = ["+experiment=ieee13_masked", "train.episodes=3", "train.solution_repeats=1", "train.progress=false"]


def sweep(tmp_path: Path, *args: str) -> tuple[subprocess.CompletedProcess, list]:
    """A multirun into tmp_path/sweep and one store; returns the process and the store's ieee13 runs."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    cmd = [sys.executable, "-m", "marl_restore", "-m", f"hydra.sweep.dir={tmp_path}/sweep", f"tracking.uri={uri}",
           *SHORT, *args]
    env = {**os.environ, "MARL_RESTORE_CACHE": str(tmp_path / "cache")}
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    client = MlflowClient(tracking_uri=uri)
    return proc, client.search_runs([client.get_experiment_by_name("ieee13").experiment_id])


def job_results(tmp_path: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((tmp_path / "sweep").glob("*/results.json"))]


@pytest.mark.slow  # sweeps: two trainings per test, launched by the plugins
@pytest.mark.parametrize("launcher, plugin", [("parallel", "hydra_plugins.hydra_joblib_launcher"),
                                              ("local", "hydra_plugins.hydra_submitit_launcher")])
def test_two_job_sweep_finishes_both_runs_in_one_store(tmp_path, launcher, plugin):
    pytest.importorskip(plugin)
    proc, runs = sweep(tmp_path, f"hydra/launcher={launcher}", "seed=0,1")
    assert sorted((r.data.tags["seed"], r.info.status) for r in runs) == [("0", "FINISHED"), ("1", "FINISHED")]
    results = job_results(tmp_path)
    assert [r["status"] for r in results] == ["complete", "complete"]
    assert {r["mlflow_run_id"] for r in results} == {r.info.run_id for r in runs}
    if launcher == "parallel":
        assert "Joblib.Parallel(n_jobs=2" in proc.stdout
    else:  # submitit ran each job as its own pickled job, with its own log
        assert len(list((tmp_path / "sweep" / ".submitit").glob("*/*_log.out"))) == 2


@pytest.mark.slow
def test_optuna_sweeper_minimises_the_returned_objective(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")
    _, runs = sweep(tmp_path, "hydra/sweeper=optuna_lr", "hydra.sweeper.n_trials=2")
    assert [r.info.status for r in runs] == ["FINISHED", "FINISHED"]
    assert len({r.data.params["agent.lr"] for r in runs}) == 2  # two sampled learning rates
    best = yaml.safe_load((tmp_path / "sweep" / "optimization_results.yaml").read_text())
    by_lr = {float(r.data.params["agent.lr"]): r.data.metrics["final/optimality_gap"] for r in runs}
    assert best["best_value"] == pytest.approx(min(by_lr.values()))
    assert by_lr[best["best_params"]["agent.lr"]] == pytest.approx(best["best_value"])


def test_objective_is_a_results_key_of_a_training_run():
    cfg = OmegaConf.create({"train": {"objective": "optimality_gap"}})
    assert objective(cfg, {"task": "train", "optimality_gap": 0.25}) == 0.25
    assert objective(cfg, {"task": "optimum", "optimum_kw": 2563.0}) is None  # not a training task
    assert objective(OmegaConf.create({"train": {"objective": "episodes_to_converge"}}),
                     {"task": "train", "episodes_to_converge": None}) is None  # did not converge
    assert objective(OmegaConf.create({"train": {"objective": None}}), {"task": "train", "optimality_gap": 0.25}) is None
    with pytest.raises(ConfigError, match="train.objective: 'gap' is not a number.*optimality_gap"):
        objective(OmegaConf.create({"train": {"objective": "gap"}}), {"task": "train", "optimality_gap": 0.25})


@pytest.mark.slow
def test_a_failing_job_is_recorded_and_the_sweep_goes_on_then_exits_non_zero(tmp_path):
    """Job 0 has a bad value, job 1 fails mid-run (its first checkpoint cannot be written), job 2 completes."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    (tmp_path / "sweep" / "job1").mkdir(parents=True)
    (tmp_path / "sweep" / "job1" / "checkpoints").write_text("not a folder")
    cmd = [sys.executable, "-m", "marl_restore", "-m", f"hydra.sweep.dir={tmp_path}/sweep",
           "hydra.sweep.subdir=job${hydra.job.num}", f"tracking.uri={uri}", *SHORT, "train.checkpoint_every=2",
           "env.horizon=0,10,11"]
    env = {**os.environ, "MARL_RESTORE_CACHE": str(tmp_path / "cache")}
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert errors[0].startswith("error: sweep job #0 (") and errors[0].endswith(
        " env.horizon=0) bad input: env.horizon: must be >= 1, got 0")
    assert errors[1].startswith("error: sweep job #1 (") and " env.horizon=10) failed: " in errors[1]
    assert errors[-1].startswith("error: 2 of 3 sweep jobs failed: #0 (env.horizon=0): env.horizon: must be >= 1")
    summary = json.loads((tmp_path / "sweep" / "sweep_summary.json").read_text())
    assert [(j["job"], j["status"]) for j in summary["jobs"]] == [(0, "bad input"), (1, "failed"), (2, "complete")]
    assert summary["failed"] == [0, 1]
    client = MlflowClient(tracking_uri=uri)
    runs = {r.info.run_id: r.info.status for r in client.search_runs([client.get_experiment_by_name("ieee13").experiment_id])}
    assert sorted(runs.values()) == ["FAILED", "FINISHED"]
    assert runs[summary["jobs"][1]["mlflow_run_id"]] == "FAILED" and runs[summary["jobs"][2]["mlflow_run_id"]] == "FINISHED"


@pytest.mark.slow  # a multirun of three jobs
def test_a_running_multirun_keeps_the_config_it_was_launched_with(tmp_path):
    """The basic launcher composes each job when it starts it: an experiment file edited (a changed value,
    a key the schema lacks) while job 0 runs changes and fails nothing of job 1, which composes from the
    sweep's snapshot, as do the package's conf/ entries."""
    extra = tmp_path / "extra" / "experiment"
    extra.mkdir(parents=True)
    snap = extra / "snap.yaml"
    snap.write_text("# @package _global_\nexperiment_name: snap\ntrain:\n  log_every: 3\n")
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    cmd = [sys.executable, "-m", "marl_restore", "-m", "--config-dir", str(tmp_path / "extra"),
           f"hydra.sweep.dir={tmp_path}/sweep", "hydra.sweep.subdir=job${hydra.job.num}", f"tracking.uri={uri}",
           *SHORT[1:], "+experiment=snap", "seed=0,1"]
    env = {**os.environ, "MARL_RESTORE_CACHE": str(tmp_path / "cache")}
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = tmp_path / "sweep" / "job0" / ".hydra" / "config.yaml"
    deadline = time.time() + 300
    while not first.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    snap.write_text("# @package _global_\nexperiment_name: snap\ntrain:\n  log_every: 9\n  nonsense: 1\n")
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert [OmegaConf.load(tmp_path / "sweep" / f"job{k}" / ".hydra" / "config.yaml").train.log_every
            for k in (0, 1)] == [3, 3]
    assert [r["status"] for r in job_results(tmp_path)] == ["complete", "complete"]
    sources = OmegaConf.load(tmp_path / "sweep" / "job1" / ".hydra" / "hydra.yaml").hydra.runtime.config_sources
    ours = [s.path for s in sources if s.provider in ("main", "command-line")]
    assert len(ours) == 2 and all(p.startswith(str((tmp_path / "sweep" / "conf_snapshot").resolve())) for p in ours)
