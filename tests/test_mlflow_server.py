"""Training against a real `mlflow server` over HTTP (sqlite backend, proxied artifacts, all in tmp_path)."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest
from mlflow.tracking import MlflowClient

STARTUP_SECONDS = 180  # a cold server takes ~30 s on 2 busy cores


@pytest.fixture
def server(tmp_path):
    with socket.socket() as s:  # a free port on the loopback
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = open(tmp_path / "server.log", "w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
         "--backend-store-uri", f"sqlite:///{tmp_path}/server.db", "--artifacts-destination", str(tmp_path / "artifacts")],
        stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + STARTUP_SECONDS
        while True:
            assert proc.poll() is None, (tmp_path / "server.log").read_text()[-3000:]
            try:
                with urllib.request.urlopen(f"{url}/health", timeout=5) as reply:
                    if reply.status == 200:
                        break
            except OSError:
                pass
            assert time.monotonic() < deadline, "mlflow server did not answer /health in time"
            time.sleep(0.5)
        yield url
    finally:  # the server and its workers (uvicorn, job runner) are one process group
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        log.close()


def test_training_logs_run_metrics_and_artifacts_to_a_tracking_server(server, tmp_path):
    cmd = [sys.executable, "-m", "marl_restore", f"hydra.run.dir={tmp_path}/run", f"tracking.uri={server}",
           "+experiment=ieee13_masked", "train.episodes=5", "train.solution_repeats=1", "train.progress=false"]
    env = {**os.environ, "MARL_RESTORE_CACHE": str(tmp_path / "cache")}
    env.pop("MLFLOW_TRACKING_URI", None)
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads((tmp_path / "run" / "results.json").read_text())

    client = MlflowClient(tracking_uri=server)
    run = client.get_run(results["mlflow_run_id"])
    assert run.info.status == "FINISHED" and client.get_experiment(run.info.experiment_id).name == "ieee13"
    assert [m.step for m in client.get_metric_history(run.info.run_id, "return")] == [1, 2, 3, 4, 5]
    assert run.data.metrics["optimality_gap"] == pytest.approx(results["optimality_gap"])
    assert run.info.artifact_uri.startswith("mlflow-artifacts:")  # uploaded through the server, not a local path
    local = client.download_artifacts(run.info.run_id, "results.json", str(tmp_path / "download"))
    assert json.loads(open(local).read()) == results
    assert list((tmp_path / "artifacts").rglob("results.json"))  # and stored where the server keeps artifacts
