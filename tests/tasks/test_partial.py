"""task=evaluate keeps its rows as it goes (issue 35: SIGTERM after 45 s left exit 143, no results, no
csv, no line): a stop ends with the rows so far and one line; evaluate.resume continues from them to
the same final results as an uninterrupted run."""

import json
import os
import signal
import threading
import time

import pytest

from marl_restore.config import compose
from marl_restore.errors import ConfigError
from marl_restore.tasks.evaluate import evaluate_task
from marl_restore.tasks.stop import Stopped

TIMING = {"solution_seconds", "decision_seconds", "optimum_seconds", "optimum_cached", "power_flows"}  # cache-dependent
COUNT = 4


def overrides(tmp_path, *extra):
    return ["scenario=random", "policy=greedy", f"scenarios.count={COUNT}", "scenarios.seed=3",
            f"tracking.uri=sqlite:///{tmp_path}/mlflow.db", *extra]


def same_rows(a, b):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in a] == \
           [{k: v for k, v in r.items() if k not in TIMING} for r in b]


def stop_after(results, rows: int, sig=signal.SIGTERM):
    """A watcher that signals this process once ``results`` holds ``rows`` rows."""
    def watch():
        for _ in range(6000):
            try:
                if json.loads(results.read_text())["scenarios_done"] >= rows:
                    os.kill(os.getpid(), sig)
                    return
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.01)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_a_stopped_evaluation_keeps_its_rows_and_resumes_to_the_same_results(tmp_path, monkeypatch, sig):
    monkeypatch.setenv("MARL_RESTORE_CACHE", str(tmp_path / "cache"))
    (tmp_path / "whole").mkdir()
    monkeypatch.chdir(tmp_path / "whole")
    whole = evaluate_task(compose(overrides(tmp_path)))
    stopped = tmp_path / "stopped"
    stopped.mkdir()
    monkeypatch.chdir(stopped)
    stop_after(stopped / "results.json", 2, sig)
    with pytest.raises(Stopped) as info:
        evaluate_task(compose(overrides(tmp_path)))
    assert info.value.signum == sig
    partial = json.loads((stopped / "results.json").read_text())
    done = partial["scenarios_done"]
    assert partial["status"] == "incomplete" and 2 <= done < COUNT and len(partial["per_scenario"]) == done
    assert info.value.note.startswith(f"{done} of {COUNT} scenarios done") and f"evaluate.resume={stopped}" in info.value.note
    assert len((stopped / "scenarios.csv").read_text().splitlines()) == done + 1
    assert not list(stopped.glob("*.tmp")) and signal.getsignal(sig) is not None
    assert same_rows(partial["per_scenario"], whole["per_scenario"][:done])
    resumed = evaluate_task(compose(overrides(tmp_path, f"evaluate.resume={stopped}")))
    assert resumed["resumed_rows"] == done and resumed["status"] == "complete"
    assert same_rows(resumed["per_scenario"], whole["per_scenario"])
    assert resumed["mean_gap"] == pytest.approx(whole["mean_gap"]) and resumed["violations"] == whole["violations"]


def test_resume_refuses_rows_of_another_evaluation(tmp_path, monkeypatch):
    (tmp_path / "results.json").write_text(json.dumps({
        "task": "evaluate", "per_scenario": [], "resume_key": {"policy": "greedy_multi"}}))
    with pytest.raises(ConfigError, match="evaluate.resume: .* ran with feeder="):
        evaluate_task(compose(overrides(tmp_path, f"evaluate.resume={tmp_path}")))
    (tmp_path / "results.json").write_text("[" * 10_000)
    with pytest.raises(ConfigError, match="evaluate.resume: .*results.json is unreadable"):
        evaluate_task(compose(overrides(tmp_path, f"evaluate.resume={tmp_path}")))
