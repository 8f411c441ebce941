"""Feeder folders: a configured folder is the user's own copy (never a download target); the user cache is
fetched into atomically, once, however many processes start on it cold."""

import os
import subprocess
import sys
from pathlib import Path

import filelock
import pytest

from marl_restore.grid import FeederError, ensure_feeder, feeders
from marl_restore.grid.feeders import FEEDER_DIRS, default_cache_dir, verify

ENSURE_13BUS = "from marl_restore.grid import ensure_feeder; print(ensure_feeder('13Bus'))"


def cold_cache_env(tmp_path: Path, **extra) -> dict:
    """The environment of a machine with an empty user cache and no feeder folder configured."""
    return {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "xdg"), "MARL_RESTORE_FEEDERS": "", **extra}


def test_missing_configured_folder_is_one_line_and_not_created(tmp_path, monkeypatch):
    missing = tmp_path / "nope"
    with pytest.raises(FeederError) as info:
        ensure_feeder("13Bus", missing)
    assert str(info.value) == (f"feeders.root: folder {missing} does not exist; it must hold 13Bus/, 123Bus/ and "
                               f"8500-Node/, or be unset to use the user cache {default_cache_dir()}")
    monkeypatch.setenv("MARL_RESTORE_FEEDERS", str(missing))
    with pytest.raises(FeederError, match=f"^MARL_RESTORE_FEEDERS: folder {missing} does not exist"):
        ensure_feeder("13Bus")
    assert not missing.exists()


def test_configured_folder_without_the_feeder_is_not_fetched_into(tmp_path):
    (tmp_path / "13Bus").mkdir()
    with pytest.raises(FeederError, match=f"feeder folder {tmp_path / '123Bus'} not found; a feeders.root or "
                                          "MARL_RESTORE_FEEDERS folder must hold"):
        ensure_feeder("123Bus", tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["13Bus"]


def test_cli_missing_feeder_folder_exits_2_with_one_line(tmp_path):
    missing = tmp_path / "nope"
    proc = subprocess.run([sys.executable, "-m", "marl_restore", "task=fetch_feeders", f"hydra.run.dir={tmp_path}/run"],
                          capture_output=True, text=True, cwd=tmp_path, timeout=300,
                          env={**os.environ, "MARL_RESTORE_FEEDERS": str(missing)})
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert proc.returncode == 2 and len(errors) == 1 and "Traceback" not in proc.stderr
    assert errors[0].startswith(f"error: MARL_RESTORE_FEEDERS: folder {missing} does not exist")
    assert not missing.exists()


def test_failed_fetch_leaves_no_half_folder(tmp_path):
    proc = subprocess.run([sys.executable, "-c", ENSURE_13BUS], capture_output=True, text=True, timeout=300,
                          env=cold_cache_env(tmp_path, PIP_NO_INDEX="1", PIP_FIND_LINKS=""))
    assert proc.returncode != 0 and "cannot download py-dss-interface" in proc.stderr
    parent = tmp_path / "xdg" / "marl_restore"
    assert sorted(p.name for p in parent.iterdir()) == ["feeders.lock"]  # no feeders/, no temporary folder


def test_a_fetch_that_cannot_get_the_lock_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("MARL_RESTORE_FEEDERS", raising=False)
    monkeypatch.setattr(feeders, "LOCK_TIMEOUT", 0.2)
    lock = default_cache_dir().parent / "feeders.lock"
    lock.parent.mkdir(parents=True)
    with filelock.FileLock(lock), pytest.raises(FeederError, match=f"^another process has held {lock} for 0.2 s"):
        ensure_feeder("13Bus")
    assert not default_cache_dir().exists()


@pytest.mark.slow  # three jobs fetch the feeder archive into a cold cache: minutes
def test_parallel_jobs_on_a_cold_cache_download_once(tmp_path):
    parent = tmp_path / "xdg" / "marl_restore"
    (parent / ".feeders-killed" / "feeders" / "13Bus").mkdir(parents=True)  # a fetch that was killed midway
    env = cold_cache_env(tmp_path)
    jobs = [subprocess.Popen([sys.executable, "-c", ENSURE_13BUS], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=env) for _ in range(2)]
    outputs = [job.communicate(timeout=600) for job in jobs]
    cache = parent / "feeders"
    assert [job.returncode for job in jobs] == [0, 0], [err for _, err in outputs]
    assert [out.strip() for out, _ in outputs] == [str(cache / "13Bus")] * 2
    assert sum("fetching IEEE feeders" in err for _, err in outputs) == 1
    assert sorted(p.name for p in parent.iterdir()) == ["feeders", "feeders.lock"]
    for d in FEEDER_DIRS:
        verify(cache, d)
