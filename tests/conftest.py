"""Shared fixtures (tests/README.md): each feeder is compiled once per test run (session scope) and handed
out in its base scenario; the tiny training runs that many tests read are trained once per session; one
optimum cache per session (empty at the start, as on a fresh clone). ``marl_cli`` runs the real command line."""
import os
import secrets
import subprocess
import sys
from pathlib import Path

import pytest

from marl_restore.grid import RestorationGrid
from marl_restore.grid.scenario import Scenario


@pytest.fixture(scope="session", autouse=True)
def session_cache(tmp_path_factory):
    """One optimum cache for the whole run, shared by in-process tasks and ``marl_cli``: every case's optimum
    is solved once per session, never read from the user's ~/.cache. Tests of the cache itself set their own.
    Its entries are signed with a session key in a temporary folder (``MARL_RESTORE_CACHE_KEY``), never the
    user's own key file (made in ~/.cache on first use when the variable is unset)."""
    folder = tmp_path_factory.mktemp("cache")
    key = tmp_path_factory.mktemp("cache_key") / "optimum-cache.key"
    key.write_bytes(secrets.token_bytes(32))
    key.chmod(0o600)
    patch = pytest.MonkeyPatch()
    patch.setenv("MARL_RESTORE_CACHE", str(folder))
    patch.setenv("MARL_RESTORE_CACHE_KEY", str(key))
    yield folder
    patch.undo()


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
    ``tmp_path`` with its own sqlite store (``mlflow.db``) and run folder ``run``, the session's optimum
    cache; the finished process, or the running one with ``background``."""

    def run_cli(tmp_path: Path, *args: str, run: str = "run", background: bool = False):
        cmd = [sys.executable, "-m", "marl_restore", f"hydra.run.dir={tmp_path}/{run}",
               f"tracking.uri=sqlite:///{tmp_path}/mlflow.db", "train.progress=false", *args]
        env = dict(os.environ)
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


def trained_once(tmp_path_factory, marl_cli, name: str, *overrides: str) -> Path:
    """A training run through the command line in a fresh folder: its run folder, with the store
    (``mlflow.db``) beside it and the console in ``stdout`` / ``stderr`` there."""
    folder = tmp_path_factory.mktemp(name)
    proc = marl_cli(folder, *overrides)
    (folder / "stdout").write_text(proc.stdout)
    (folder / "stderr").write_text(proc.stderr)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return folder / "run"


@pytest.fixture(scope="session")
def masked_run(tmp_path_factory, marl_cli) -> Path:
    """IEEE13 ieee13_masked, 30 episodes, seed 3: the run folder (policy/, checkpoints/, results.json)."""
    return trained_once(tmp_path_factory, marl_cli, "masked_run", "+experiment=ieee13_masked", "train.episodes=30",
                        "seed=3")


@pytest.fixture(scope="session")
def pinned_run(tmp_path_factory, marl_cli) -> Path:
    """The pinned run: ieee13_masked, 20 episodes, seed 5 (what a seed gives is pinned in test_equivalence)."""
    return trained_once(tmp_path_factory, marl_cli, "pinned_run", "+experiment=ieee13_masked", "train.episodes=20",
                        "seed=5")


SCENARIOS_RUN = ("+experiment=ieee13_scenarios", "env.communication=none", "agent.algorithm=iql", "train.refusals=true", "train.episodes=12", "train.solution_repeats=1",
                 "train.demonstrations=5", "train.eval_every=3", "train.validation_scenarios=3")


@pytest.fixture(scope="session")
def scenarios_run(tmp_path_factory, marl_cli) -> Path:
    """IEEE13 ieee13_scenarios (local observations, random scenarios, demonstrations), 12 episodes with a
    check every 3 on 3 validation scenarios, trained joint: a learned policy for task=evaluate."""
    return trained_once(tmp_path_factory, marl_cli, "scenarios_run", *SCENARIOS_RUN)
