"""The tracking store as a user meets it: checked before any work (one line, exit 2), and task=report
telling live RUNNING runs from those whose process is gone. Real sqlite stores and sockets, no mocks."""

import os
import signal
import socket
import subprocess
import sys

import pytest

from marl_restore.config import compose
from marl_restore.tracking import Tracker
from marl_restore.tasks.report import report_task


@pytest.mark.slow  # four processes; the same checks in-process: test_store_faults, test_report
def test_a_store_that_cannot_be_used_is_one_line_before_any_work(tmp_path):
    (tmp_path / "garbage.db").write_text("not a database\n" * 100)
    (tmp_path / "a_file").write_text("")
    with socket.socket() as refused, socket.socket() as silent:
        refused.bind(("127.0.0.1", 0))  # bound, not listening: connections are refused
        silent.bind(("127.0.0.1", 0))
        silent.listen()  # connections are taken, never answered
        cases = {
            f"http://127.0.0.1:{refused.getsockname()[1]}": "does not answer (ConnectionRefusedError",
            f"http://127.0.0.1:{silent.getsockname()[1]}": "does not answer (TimeoutError: timed out; waited at most 1",
            f"sqlite:///{tmp_path}/garbage.db": "garbage.db is not a usable sqlite database (DatabaseError: file is",
            f"sqlite:///{tmp_path}/a_file/mlflow.db": "cannot create the folder of the MLflow store",
        }
        env = {**os.environ, "MARL_RESTORE_CACHE": str(tmp_path / "cache")}
        procs = {uri: subprocess.Popen([sys.executable, "-m", "marl_restore", f"tracking.uri={uri}",
                                        "tracking.timeout=1", f"hydra.run.dir={tmp_path}/run{i}"], cwd=tmp_path,
                                       env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for i, uri in enumerate(cases)}
        for uri, proc in procs.items():
            out, err = proc.communicate(timeout=120)  # MLflow's own retries took 271 s on a refused port
            assert proc.returncode == 2 and err.splitlines() == [err.strip()], (uri, err[-2000:])
            assert err.startswith("error: tracking.uri: ") and uri.split("///")[-1] in err and cases[uri] in err, err
            assert "Traceback" not in err and not out
    assert not list(tmp_path.glob("run*/results.json")) and not (tmp_path / "cache").exists()  # no work done


def test_report_skips_running_runs_whose_process_is_gone(tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    cfg = compose([f"tracking.uri={uri}"])
    code = ("import sys, time; from marl_restore.config import compose; from marl_restore.tracking import Tracker\n"
            f"tracker = Tracker(compose(['tracking.uri={uri}']), 'ieee13', 'killed', {{}}, directory='.')\n"
            "print(tracker.run_id, flush=True); time.sleep(600)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=tmp_path, stdout=subprocess.PIPE, text=True)
    killed = proc.stdout.readline().strip()
    proc.send_signal(signal.SIGKILL)  # MLflow cannot end the run: it stays RUNNING
    proc.wait()
    with Tracker(cfg, "ieee13", "done", {}, directory=tmp_path) as done:
        done.log({"final/optimality_gap": 0.25, "final/episodes": 5}, step=5)
    live = Tracker(cfg, "ieee13", "live", {}, directory=tmp_path)  # this process: alive
    reused = Tracker(cfg, "ieee13", "reused", {"pid_started": "1"}, directory=tmp_path)  # a live pid, not the run's
    elsewhere = Tracker(cfg, "ieee13", "elsewhere", {"host": "another-host"}, directory=tmp_path)
    for tracker in (live, reused, elsewhere):
        tracker.flush()

    out = report_task(compose([f"tracking.uri={uri}", f"report.dir={tmp_path}/report"]))
    assert [(r["experiment"], r["runs"], r["optimality_gap"]) for r in out["rows"]] == [("done", 1, 0.25)]
    assert out["running"] == [live.run_id] and out["elsewhere"] == [elsewhere.run_id]
    assert sorted(out["stale"]) == sorted([killed, reused.run_id])
