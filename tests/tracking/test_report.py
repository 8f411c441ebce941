"""task=report: the summary table rebuilt from a real MLflow store (sqlite in a temp dir)."""

import json
import os
import subprocess
import sys

import pytest
from mlflow.tracking import MlflowClient

from marl_restore.tracking.report import format_table, summarize


def test_report_rebuilds_the_run_from_the_store(tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    env = {**os.environ, "MARL_RESTORE_CACHE": str(tmp_path / "cache")}
    for seed in (0, 1):
        proc = subprocess.run([sys.executable, "-m", "marl_restore", "+experiment=ieee13_masked", "train.episodes=10",
                               f"seed={seed}", f"hydra.run.dir={tmp_path}/run{seed}", f"tracking.uri={uri}",
                               "train.progress=false"], cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
    results = [json.loads((tmp_path / f"run{seed}" / "results.json").read_text()) for seed in (0, 1)]
    (row,) = summarize(MlflowClient(tracking_uri=uri), "ieee13")
    gaps = sorted(r["optimality_gap"] for r in results)
    assert row["experiment"] == "ieee13_masked" and row["runs"] == 2 and row["seeds"] == ["0", "1"]
    assert row["episodes"] == 10
    assert (row["optimality_gap_min"], row["optimality_gap_max"]) == (gaps[0], gaps[1])
    assert abs(row["optimality_gap"] - sum(gaps) / 2) < 1e-12  # the median of two
    table = format_table([row])
    assert "| ieee13_masked | 2 | 10 |" in table and f"[{gaps[0]:.4f}, {gaps[1]:.4f}]" in table


def test_report_groups_by_config_and_counts_each_seed_once(tmp_path):
    """Runs made directly in a real sqlite store: one name, two configs (lr), seed 0 run twice with one config."""
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    experiment = client.create_experiment("ieee13")

    def run(seed, lr, gap, folder):
        r = client.create_run(experiment, run_name="ieee13_masked", tags={"seed": str(seed)})
        client.log_param(r.info.run_id, "agent.lr", lr)
        client.log_param(r.info.run_id, "seed", str(seed))
        client.log_param(r.info.run_id, "tracking.uri", folder)  # paths do not split a group
        client.log_metric(r.info.run_id, "final/optimality_gap", gap)
        client.set_terminated(r.info.run_id, "FINISHED")

    run(0, "0.001", 0.3, "a")
    run(0, "0.001", 0.1, "b")  # the same seed and config again: only this newer one counts
    run(1, "0.001", 0.2, "a")
    run(0, "0.5", 0.9, "a")
    rows = {r["runs"]: r for r in summarize(client, "ieee13")}
    assert sorted(rows) == [1, 2]
    assert rows[2]["seeds"] == ["0", "1"] and rows[2]["optimality_gap"] == pytest.approx(0.15)
    assert rows[1]["optimality_gap"] == 0.9 and rows[1]["experiment"].startswith("ieee13_masked [config ")
