"""Stop signals on the command line (issue 35): SIGINT to training exited 1 with a traceback saying
SIGTERM; SIGTERM to task=evaluate exited 143 with nothing kept and no line."""

import json
import signal
import time

import pytest
from mlflow.tracking import MlflowClient

SHORT = ["+experiment=ieee13_masked", "train.eval_every=3", "train.solution_repeats=1", "train.progress=false",
         "train.log_every=1"]


def wait_for(path_glob, proc, timeout=900):
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        found = path_glob()
        if found:
            return found
        time.sleep(0.2)
    raise AssertionError(proc.stderr.read() if proc.poll() is not None else "not reached in time")


@pytest.mark.slow
def test_sigint_to_training_says_sigint_and_exits_130_interrupted(tmp_path, marl_cli):
    proc = marl_cli(tmp_path, *SHORT, "train.episodes=400", "train.checkpoint_every=1", background=True)
    run = tmp_path / "run"
    wait_for(lambda: list((run / "checkpoints").glob("episode_*")) if (run / "checkpoints").is_dir() else [], proc)
    proc.send_signal(signal.SIGINT)
    start = time.perf_counter()
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-3000:]
    assert time.perf_counter() - start < 30  # within an episode, not the rest of the run
    assert "Traceback" not in err and "SIGTERM" not in err
    (line,) = [x for x in err.splitlines() if x.startswith("train: stopped by SIGINT")]
    assert "interrupted at episode" in line and "train.resume=" in line
    results = json.loads((run / "results.json").read_text())
    assert results["status"] == "interrupted" and results["error"] == "Stopped: SIGINT"
    client = MlflowClient(f"sqlite:///{tmp_path}/mlflow.db")
    mlrun = client.get_run(results["mlflow_run_id"])
    assert mlrun.info.status == "KILLED" and mlrun.data.tags["status"] == "interrupted"
    assert not list(run.rglob("*.tmp")) and not list(run.rglob(".tmp-*"))


@pytest.mark.slow
def test_sigterm_to_evaluate_keeps_the_rows_and_says_so(tmp_path, marl_cli):
    proc = marl_cli(tmp_path, "task=evaluate", "scenario=random", "policy=greedy", "scenarios.count=5000",
                    background=True)
    results = tmp_path / "run" / "results.json"
    wait_for(lambda: results.exists() and json.loads(results.read_text())["scenarios_done"] >= 2, proc)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in err, err[-3000:]
    saved = json.loads(results.read_text())
    (line,) = [x for x in err.splitlines() if x.startswith("evaluate: stopped by SIGTERM")]
    assert f"{saved['scenarios_done']} of 5000 scenarios done" in line and saved["status"] == "incomplete"
