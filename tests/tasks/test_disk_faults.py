"""A full disk or an unusable run directory (issue 35): a 0-byte results.json.tmp and a torn
checkpoints/.tmp-* were left, MLflow said FAILED while the tag said running, and a run directory that
cannot be made gave a traceback from inside Hydra. Now: one error line, nothing torn left. Real
writes: /dev/full (ENOSPC) and RLIMIT_FSIZE (EFBIG) as the full disk."""

import contextlib
import logging
import resource
import signal
import subprocess
import sys

import pytest
import torch

from marl_restore.errors import OutputError
from marl_restore.loops import checkpoint as ckpt
from marl_restore.results import write_results


@contextlib.contextmanager
def file_size_limit(size: int):
    """Writes beyond ``size`` bytes fail (EFBIG) in this process, as on a full disk."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    previous = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (size, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, previous)


def test_results_on_a_full_disk_are_one_error_and_no_tmp(tmp_path):
    (tmp_path / "results.json.tmp").symlink_to("/dev/full")
    with pytest.raises(OutputError, match=r"cannot write .*results.json \(No space left on device\)"):
        write_results({"task": "optimum"}, tmp_path)
    assert not list(tmp_path.iterdir())


def test_a_checkpoint_on_a_full_disk_leaves_no_torn_folder(tmp_path):
    state = {"weights": torch.zeros(200_000)}
    with file_size_limit(64 * 1024), pytest.raises(OutputError, match="cannot write .*episode_0000003 .*disk full"):
        ckpt.write(tmp_path, 3, state, "seed: 0\n", {})
    assert not list(tmp_path.iterdir())
    assert ckpt.write(tmp_path, 3, state, "seed: 0\n", {}).name == "episode_0000003"  # room again: written


def test_cli_full_disk_under_the_run_directory_is_one_error_line(tmp_path, marl_cli):
    run = tmp_path / "run"
    run.mkdir()
    (run / "results.json.tmp").symlink_to("/dev/full")
    proc = marl_cli(tmp_path, "task=optimum", "feeder=ieee13")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    (line,) = [x for x in proc.stderr.splitlines() if x.startswith("error:")]
    assert f"cannot write {run / 'results.json'} (No space left on device)" in line
    assert not (run / "results.json.tmp").exists() and not (run / "results.json").exists()


def test_cli_run_directory_that_cannot_be_made_is_one_error_line(tmp_path, marl_cli):
    proc = marl_cli(tmp_path, "task=optimum", "feeder=ieee13", run="../blocker/run")
    assert proc.returncode == 0  # a normal folder works
    (tmp_path / "afile").write_text("")
    proc = marl_cli(tmp_path, "task=optimum", "feeder=ieee13", run="afile/run")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines() == [f"error: hydra.run.dir: cannot write {tmp_path}/afile/run "
                                                f"({tmp_path}/afile is not a folder)"]


def test_cli_job_log_on_a_full_disk_is_one_warning_not_logging_tracebacks(tmp_path, marl_cli):
    """A full disk fails the job log's writes too: Python's logging printed '--- Logging error ---' and a
    traceback for every record. Now one warning naming the log; the run's own files and exit as ever."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "__main__.log").symlink_to("/dev/full")
    proc = marl_cli(tmp_path, "task=optimum", "feeder=ieee13")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr and "Logging error" not in proc.stderr, \
        proc.stderr[-2000:]
    (line,) = proc.stderr.splitlines()
    assert line == f"warning: cannot write the job log {run / '__main__.log'} (No space left on device)"
    assert (run / "results.json").is_file()


def _file_size_limit(size: int):
    def limit():  # in the child: writes beyond ``size`` bytes fail (EFBIG), as on a full disk
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
    return limit


def test_cli_run_directory_on_a_full_disk_is_one_error_line_before_hydra(tmp_path):
    """No room for Hydra's own files: a traceback from inside Hydra and a 0-byte .hydra/config.yaml were left."""
    cmd = [sys.executable, "-m", "marl_restore", "task=optimum", "feeder=ieee13", f"hydra.run.dir={tmp_path}/run",
           f"tracking.uri=sqlite:///{tmp_path}/mlflow.db"]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          preexec_fn=_file_size_limit(1024))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.stderr.splitlines() == [f"error: hydra.run.dir: cannot write {tmp_path}/run (File too large)"]
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_failure_that_cannot_be_recorded_is_a_warning_beside_the_one_error(tmp_path, caplog):
    """A full disk fails the checkpoint, then the failed run's results.json: the second was a second
    ``error:`` line before the run's own one."""
    from types import SimpleNamespace

    from marl_restore.config import compose
    from marl_restore.loops.bookkeeping import RunBook
    from marl_restore.tracking import Tracker

    out = tmp_path / "run"
    out.mkdir()
    (out / "results.json.tmp").symlink_to("/dev/full")
    cfg = compose([f"tracking.uri=sqlite:///{tmp_path}/mlflow.db"])
    tracker = Tracker(cfg, "ieee13", "full", {}, directory=out)
    book = SimpleNamespace(results={"task": "train"}, violations_train=0, last_checkpoint=None, out=out, cfg=cfg)
    caplog.set_level(logging.INFO, logger="marl_restore")
    RunBook.fail(book, OutputError(f"cannot write {out}/checkpoints/episode_0000010 (disk full?)"), tracker)
    tracker.end("FAILED")
    assert [r.levelno for r in caplog.records if r.levelno >= logging.WARNING] == [logging.WARNING]
    assert "cannot write" in caplog.records[-1].getMessage() and not (out / "results.json").exists()
