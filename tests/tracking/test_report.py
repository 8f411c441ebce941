"""task=report: the summary table rebuilt from a real MLflow store (sqlite in a temp dir)."""

import json
import os
import subprocess
import sys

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
