"""Shared fixtures: each feeder is compiled once per test run (session scope) and handed out in its base
scenario; tests that change a grid's options build their own. ``marl_cli`` runs the real command line."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from marl_restore.grid import RestorationGrid
from marl_restore.grid.scenario import Scenario


@pytest.fixture(scope="session")
def shared_grid():
    """``shared_grid(name, **options)``: a RestorationGrid built once per session per (name, options),
    back in the base scenario (every DER and load as rated, spec weights, nothing out of service)."""

    _grids = {}

    def get(name: str, **options) -> RestorationGrid:
        key = (name, tuple(sorted(options.items())))
        if key not in _grids:
            _grids[key] = RestorationGrid(name, **options)
        grid = _grids[key]
        grid.set_scenario(Scenario())
        return grid

    return get


@pytest.fixture(scope="session")
def marl_cli():
    """``marl_cli(tmp_path, *overrides, run="run", background=False)``: ``python -m marl_restore`` in
    ``tmp_path`` with its own sqlite store (``mlflow.db``), optimum cache and run folder ``run``; the
    finished process, or the running one with ``background``."""

    def run_cli(tmp_path: Path, *args: str, run: str = "run", background: bool = False):
        cmd = [sys.executable, "-m", "marl_restore", f"hydra.run.dir={tmp_path}/{run}",
               f"tracking.uri=sqlite:///{tmp_path}/mlflow.db", "train.progress=false", *args]
        env = {**os.environ, "MARL_RESTORE_CACHE": str(tmp_path / "cache")}
        if background:
            return subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        return subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)

    return run_cli
