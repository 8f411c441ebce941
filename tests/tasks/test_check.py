"""task=check: user switching plans checked state by state on one engine build."""

import json
import subprocess
import sys

import numpy as np
import pytest
from marl_restore.config import compose

from marl_restore.errors import ConfigError
from marl_restore.grid import RestorationGrid
from marl_restore.tasks.check import check_task, read_plan


def test_check_agrees_with_the_engine_on_random_states(tmp_path, shared_grid):
    grid = shared_grid("ieee123")
    rng = np.random.default_rng(3)
    states = [[int(x) for x in rng.random(len(grid.breaker_names)) < p] for p in (0.1, 0.3, 0.5, 0.7, 0.9)]
    named = [b for b, s in zip(grid.breaker_names, states[0]) if s]
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps(states + [named]))
    out = check_task(compose(["feeder=ieee123", f"plan={plan}", "feeder.cache_size=0"]))
    assert len(out["states"]) == 6 and out["states"][5]["state"] == states[0]
    for row, state in zip(out["states"], states + [states[0]]):
        truth = grid.evaluate_fresh(state)
        assert row["feasible"] == truth.feasible
        assert row["restored_weighted"] == pytest.approx(truth.restored_weighted)
        assert row["restored_kw"] == pytest.approx(truth.restored_kw, nan_ok=True)
        assert {v["limit"] for v in row["violations"]} == set(truth.violations)
    assert any(r["feasible"] for r in out["states"]) and not all(r["feasible"] for r in out["states"])


@pytest.mark.parametrize("content, message", [
    ('[[0, 1]]', "2 entries, the case has 9 breakers"),
    ('[["cb634", "nope"]]', "unknown breaker 'nope'"),
    ('[[0, 1, 1, 0, 0, 0, 1, 0, 2]]', "other than 0/1"),
    ('[["cb634", 1]]', "mixes names and numbers"),
    ('{"states": []}', "expected a non-empty list"),
    ('[[0, 1', "not valid JSON"),
])
def test_bad_plans_are_one_line(tmp_path, content, message):
    plan = tmp_path / "plan.json"
    plan.write_text(content)
    with pytest.raises(ConfigError, match=message) as err:
        read_plan(str(plan), RestorationGrid("ieee13").breaker_names)
    assert str(plan) in str(err.value) and "\n" not in str(err.value)


def test_cli_rejects_a_bad_plan_with_exit_2(tmp_path):
    plan = tmp_path / "plan.json"
    plan.write_text('[["cb999"]]')
    proc = subprocess.run([sys.executable, "-m", "marl_restore", "task=check", f"plan={plan}",
                           f"hydra.run.dir={tmp_path / 'run'}"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == f"error: {plan}: state [0]: unknown breaker 'cb999' " \
                                                   "(the case has 9, e.g. cb646, cb645, cb634)"
