"""A full disk or an unusable run directory (issue 35): a 0-byte results.json.tmp and a torn
checkpoints/.tmp-* were left, MLflow said FAILED while the tag said running, and a run directory that
cannot be made gave a traceback from inside Hydra. Now: one error line, nothing torn left. Real
writes: /dev/full (ENOSPC) and RLIMIT_FSIZE (EFBIG) as the full disk."""

import contextlib
import resource
import signal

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
