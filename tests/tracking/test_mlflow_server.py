"""Training against a real `mlflow server` over HTTP (sqlite backend, proxied artifacts, all in tmp_path),
and the server killed mid-run: restarted (everything delivered) or gone for good (the local fallback store)."""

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

from marl_restore.config import compose
from marl_restore.tasks.evaluate import evaluate_task

pytestmark = pytest.mark.slow  # each test starts a real mlflow server (~30 s cold on 2 busy cores)

STARTUP_SECONDS = 180  # a cold server takes ~30 s on 2 busy cores


class Server:
    """`mlflow server` on a fixed loopback port; killed and started again on the same port and store."""

    def __init__(self, folder):
        self.folder, self.proc = folder, None
        with socket.socket() as s:  # a free port on the loopback
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"

    def start(self):
        log = open(self.folder / "server.log", "a")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "mlflow", "server", "--host", "127.0.0.1", "--port", str(self.port), "--workers",
             "1", "--backend-store-uri", f"sqlite:///{self.folder}/server.db", "--artifacts-destination",
             str(self.folder / "artifacts")], stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + STARTUP_SECONDS
        while True:
            assert self.proc.poll() is None, (self.folder / "server.log").read_text()[-3000:]
            try:
                with urllib.request.urlopen(f"{self.url}/health", timeout=5) as reply:
                    if reply.status == 200:
                        return
            except OSError:
                pass
            assert time.monotonic() < deadline, "mlflow server did not answer /health in time"
            time.sleep(0.5)

    def stop(self, sig=signal.SIGTERM):
        """The server and its workers (uvicorn, job runner) are one process group."""
        if self.proc is None or self.proc.poll() is not None:
            return
        os.killpg(self.proc.pid, sig)
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        with pytest.raises(OSError):  # nothing answers on the port any more
            urllib.request.urlopen(f"{self.url}/health", timeout=2)


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    server = Server(tmp_path_factory.mktemp("server"))
    yield server
    server.stop()


@pytest.fixture
def server(running):
    """The module's server, started again if a test killed it."""
    if running.proc is None or running.proc.poll() is not None:
        running.start()
    return running


def train(tmp_path, server, *args, background=False):
    cmd = [sys.executable, "-m", "marl_restore", f"hydra.run.dir={tmp_path}/run", f"tracking.uri={server.url}",
           "+experiment=ieee13_masked", "train.solution_repeats=1", "train.progress=false", *args]
    env = {**os.environ, "MARL_RESTORE_CACHE": str(tmp_path / "cache")}
    env.pop("MLFLOW_TRACKING_URI", None)
    if background:
        return subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=open(tmp_path / "stdout", "w"),
                                stderr=subprocess.STDOUT, text=True)
    return subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)


def test_training_logs_run_metrics_and_artifacts_to_a_tracking_server(server, tmp_path, monkeypatch):
    proc = train(tmp_path, server, "train.episodes=5", "tracking.log_checkpoints=true")
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads((tmp_path / "run" / "results.json").read_text())

    client = MlflowClient(tracking_uri=server.url)
    run = client.get_run(results["mlflow_run_id"])
    assert run.info.status == "FINISHED" and client.get_experiment(run.info.experiment_id).name == "ieee13"
    assert [m.step for m in client.get_metric_history(run.info.run_id, "train/return")] == [1, 2, 3, 4, 5]
    assert run.data.metrics["final/optimality_gap"] == pytest.approx(results["optimality_gap"])
    assert run.info.artifact_uri.startswith("mlflow-artifacts:")  # uploaded through the server, not a local path
    local = client.download_artifacts(run.info.run_id, "results.json", str(tmp_path / "download"))
    assert json.loads(open(local).read()) == results
    assert list((server.folder / "artifacts").rglob("results.json"))  # and stored where the server keeps artifacts
    assert {"checkpoints/episode_0000005/state.pt", "checkpoints/episode_0000005/manifest.json"} <= {
        a.path for a in client.list_artifacts(run.info.run_id, "checkpoints/episode_0000005")}  # log_checkpoints

    (model,) = [m for m in client.search_logged_models([run.info.experiment_id]) if m.source_run_id == run.info.run_id]
    monkeypatch.chdir(tmp_path)
    for source in (f"runs:/{run.info.run_id}", f"models:/{model.model_id}"):  # the policy read back over HTTP
        out = evaluate_task(compose([f"tracking.uri={server.url}", f"policy={source}"]))
        assert out["policy_kind"] == "learned" and out["per_scenario"][0]["restored_weighted"] == pytest.approx(
            results["restored_weighted"])


def start_and_kill_the_server_mid_run(tmp_path, server, *args):
    """A training in the background; once the server holds its first metrics, the server is SIGKILLed."""
    proc = train(tmp_path, server, "train.episodes=40", "train.log_every=5", "tracking.timeout=2", *args,
                 background=True)
    client, deadline = MlflowClient(tracking_uri=server.url), time.monotonic() + 300
    while True:
        assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "stdout").read_text()[-3000:]
        runs = client.search_runs([e.experiment_id for e in client.search_experiments()],
                                  "attributes.status = 'RUNNING'")
        if runs and client.get_metric_history(runs[0].info.run_id, "train/return"):
            break
        time.sleep(0.2)
    server.stop(signal.SIGKILL)
    return proc, runs[0].info.run_id


def test_a_server_down_mid_run_gets_everything_once_it_is_back(server, tmp_path):
    proc, run_id = start_and_kill_the_server_mid_run(tmp_path, server, "tracking.retry_seconds=240")
    server.start()  # the run ends meanwhile, or soon after: its deliveries are retried until then
    assert proc.wait(timeout=600) == 0, (tmp_path / "stdout").read_text()[-3000:]
    out = (tmp_path / "stdout").read_text()
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert results["mlflow_run_id"] == run_id and results["status"] == "complete" and "tracking_fallback" not in results
    assert f"warning: tracking: the MLflow store {server.url} failed" in out and "answers again" in out

    client = MlflowClient(tracking_uri=server.url)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED" and run.data.tags["status"] == "complete"
    assert [m.step for m in client.get_metric_history(run_id, "train/return")] == list(range(1, 41))  # each once
    assert run.data.metrics["final/restored_kw"] == pytest.approx(results["restored_kw"])
    assert {"results.json", "policy", "config.yaml"} <= {a.path for a in client.list_artifacts(run_id)}


def test_a_server_gone_for_good_leaves_the_run_in_a_local_fallback_store(server, tmp_path):
    proc, run_id = start_and_kill_the_server_mid_run(tmp_path, server, "tracking.retry_seconds=2")
    assert proc.wait(timeout=600) == 0, (tmp_path / "stdout").read_text()[-3000:]
    out = (tmp_path / "stdout").read_text()
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    fallback = results["tracking_fallback"]
    assert fallback["uri"] == f"sqlite:///{tmp_path}/run/fallback/mlflow.db" and fallback["original_run_id"] == run_id
    assert f"is in the local store {fallback['uri']}, run {fallback['run_id']}" in out

    client = MlflowClient(tracking_uri=fallback["uri"])
    run = client.get_run(fallback["run_id"])
    assert run.info.status == "FINISHED" and run.info.run_name == "ieee13_masked"
    assert run.data.tags["fallback_of"] == f"{server.url} run {run_id}" and run.data.params["train.episodes"] == "40"
    assert [m.step for m in client.get_metric_history(run.info.run_id, "train/return")] == list(range(1, 41))
    assert run.data.metrics["final/restored_kw"] == pytest.approx(results["restored_kw"])
    assert {"results.json", "policy", "config.yaml"} <= {a.path for a in client.list_artifacts(run.info.run_id)}
    (model,) = client.search_logged_models([run.info.experiment_id])
    assert model.source_run_id == run.info.run_id
