"""task=evaluate with its per-scenario optima solved in worker processes first (optimum.workers)."""

import pytest

from marl_restore.config import compose
from marl_restore.errors import ConfigError
from marl_restore.tasks.evaluate import evaluate_task

TIMING = ("solution_seconds", "decision_seconds", "optimum_seconds", "optimum_cached", "power_flows")


@pytest.mark.slow  # two spawned workers import torch and build their grids
def test_optima_from_worker_processes_give_the_serial_evaluation(tmp_path, monkeypatch):
    overrides = ["task=evaluate", "feeder=ieee123", "scenario=random", "policy=greedy", "scenarios.count=4"]
    rows = {}
    for workers in (1, 2):
        folder = tmp_path / f"w{workers}"
        folder.mkdir()
        monkeypatch.chdir(folder)
        monkeypatch.setenv("MARL_RESTORE_CACHE", str(folder / "cache"))
        out = evaluate_task(compose([*overrides, f"optimum.workers={workers}"]))
        rows[workers] = [{k: v for k, v in r.items() if k not in TIMING} for r in out["per_scenario"]]
        if workers == 2:
            assert all(r["optimum_cached"] for r in out["per_scenario"])  # the loop read the workers' optima
    assert rows[1] == rows[2]


def test_worker_optima_need_the_cache():
    with pytest.raises(ConfigError, match=r"optimum.workers: .*\(optimum.cache=true\)"):
        compose(["task=evaluate", "optimum.workers=2", "optimum.cache=false"])
