"""A store that stops answering mid-run (issue 35): each delivery to a locked sqlite store blocked the
training loop ~21 s and MLflow printed its tracebacks. Now a stalled store costs the loop at most
``tracking.timeout`` once per retry window, with one warning line; the run ends in the original store
when it comes back, or is in the fallback store marked as the same run. Real sqlite stores, real locks."""

import logging
import sqlite3
import time
from pathlib import Path

from mlflow.tracking import MlflowClient

from marl_restore.config import compose
from marl_restore.tracking import Tracker


def tracker(tmp_path: Path, retry_seconds: float) -> Tracker:
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    cfg = compose([f"tracking.uri={uri}", "tracking.timeout=1", f"tracking.retry_seconds={retry_seconds}"])
    return Tracker(cfg, "ieee13", "locked", {}, directory=tmp_path / "run")


def lock(tmp_path: Path) -> sqlite3.Connection:
    """Another connection holding an exclusive transaction: every MLflow call waits on the file."""
    connection = sqlite3.connect(tmp_path / "mlflow.db", isolation_level=None)
    connection.execute("BEGIN EXCLUSIVE")
    return connection


def test_a_locked_store_costs_the_loop_one_timeout_and_one_warning(tmp_path, caplog, capfd):
    t = tracker(tmp_path, retry_seconds=60)
    t.log({"train/return": 0.0}, step=1)
    assert t.flush()
    held = lock(tmp_path)
    caplog.set_level(logging.INFO, logger="marl_restore")
    start = time.perf_counter()
    for episode in range(2, 40):  # a training loop flushing every episode
        t.log({"train/return": float(episode)}, step=episode)
        t.flush()
    stalled = time.perf_counter() - start
    assert stalled < 1 + 1.0, stalled  # one tracking.timeout, not ~21 s per delivery
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "no answer within tracking.timeout=1 s" in warnings[0].getMessage()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "OperationalError" not in err, err[-2000:]
    held.execute("COMMIT")
    held.close()
    t.end("FINISHED")
    assert t.fallback is None
    client = MlflowClient(f"sqlite:///{tmp_path}/mlflow.db")
    assert client.get_run(t.run_id).info.status == "FINISHED"
    assert [m.step for m in client.get_metric_history(t.run_id, "train/return")] == list(range(1, 40))


def test_a_store_locked_past_the_end_leaves_the_run_in_the_fallback_as_the_same_run(tmp_path, capfd):
    t = tracker(tmp_path, retry_seconds=2)
    held = lock(tmp_path)
    t.log({"train/return": 1.0}, step=1)
    t.end("FINISHED")
    held.execute("ROLLBACK")
    held.close()
    assert t.fallback and t.fallback["original_run_id"] == t.run_id
    client = MlflowClient(t.fallback["uri"])
    run = client.get_run(t.fallback["run_id"])
    assert run.info.status == "FINISHED" and run.data.tags["fallback_of"].endswith(f"run {t.run_id}")
    assert "Traceback" not in capfd.readouterr().err
