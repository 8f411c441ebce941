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


@pytest.fixture(scope="session")
def joint_conflict():
    """``joint_conflict(env)``: {group: action} of a two-agent env at its post-outage state, two closes
    that each fit alone (the other agent staying) but not together."""

    def find(env) -> dict[str, int]:
        g1, g2 = env.group_names
        state = env.grid.post_outage_state
        masks, changes, valid = env.action_masks(state), env.actions.changes, env.is_joint_valid
        stay = {g: env.actions.stay(g, state) for g in (g1, g2)}
        return next({g1: a, g2: b} for a in masks[g1].nonzero().flatten().tolist()
                    for b in masks[g2].nonzero().flatten().tolist()
                    if changes(g1, a, state) and changes(g2, b, state) and not valid({g1: a, g2: b}, state)
                    and valid({g1: a, g2: stay[g2]}, state) and valid({g1: stay[g1], g2: b}, state))

    return find
