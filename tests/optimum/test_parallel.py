"""Per-scenario optima in worker processes (optimum.parallel.fill_optima) equal the serial ones, field by
field (timings aside), and fill the cache under the keys a serial solve reads, signed with the key this
process reads."""

import dataclasses
import json

import pytest

from marl_restore.config import compose
from marl_restore.env.restoration import sampler
from marl_restore.grid import RestorationGrid
from marl_restore.grid.scenario import draw_scenario
from marl_restore.grid.feeders import feeder_root
from marl_restore.optimum import fill_optima, optimum_from_config
from marl_restore.optimum.signature import cache_secret, signature_problem

TIMINGS = ("seconds", "milp_build_seconds", "milp_solve_seconds", "verify_seconds", "cached")


def without_timings(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in TIMINGS}


def test_a_scenario_s_optimum_does_not_depend_on_what_was_solved_before(tmp_path, monkeypatch):
    """What makes workers agree with the serial run: the same summary whatever order (here, whatever
    process history) the scenarios come in."""
    monkeypatch.setenv("MARL_RESTORE_CACHE", str(tmp_path / "cache"))
    cfg = compose(["feeder=ieee13", "scenario=random", "optimum.method=milp", "optimum.cache=false",
                   "optimum.milp.solver=scip"])
    forward = fill_optima(cfg, [0, 1, 2])
    backward = fill_optima(cfg, [2, 1, 0])[::-1]
    assert [without_timings(a) for a in forward] == [without_timings(b) for b in backward]
    assert len({s["optimum_weighted"] for s in forward}) == 3


# spawned workers import torch and build their grids: over 20 s on a loaded 2-core machine
@pytest.mark.slow
@pytest.mark.parametrize("feeder, solver, indices", [
    ("ieee13", "scip", [0, 1, 2, None]),
    ("ieee123", "highs", list(range(4))), ("ieee123", "scip", list(range(4)))])
def test_two_workers_give_the_serial_optima_and_fill_the_cache(tmp_path, monkeypatch, feeder, solver, indices):
    monkeypatch.setenv("MARL_RESTORE_CACHE", str(tmp_path / "cache"))
    cfg = compose([f"feeder={feeder}", "scenario=random", "optimum.method=milp", f"optimum.milp.solver={solver}"])
    parallel = fill_optima(cfg, indices, workers=2)  # writes the cache (optimum.cache=true)
    serial = fill_optima(dataclasses.replace(cfg, optimum=dataclasses.replace(cfg.optimum, cache=False)), indices)
    assert len(serial) == len(parallel) == len(indices) and not any(s["cached"] for s in parallel + serial)
    for a, b in zip(serial, parallel):
        assert a["status"] == "optimal"
        assert without_timings(a) == without_timings(b)  # bit for bit: states, answers, bounds, cut counts
    assert len({s["cache_key"] for s in serial}) == len(indices)  # one scenario each
    entries = [json.loads(p.read_text()) for p in (tmp_path / "cache" / "optimum").glob("*.json")]
    assert len(entries) == len(indices) and all(signature_problem(e, cache_secret()) is None for e in entries)
    grid = RestorationGrid.from_config(cfg)
    draws = sampler(cfg, cfg.scenarios.split, cfg.scenarios.seed)
    for index, summary in zip(indices[:2], parallel):
        draw_scenario(grid, draws, index)
        again = optimum_from_config(grid, cfg)  # what task=evaluate reads
        assert again["cached"] and again["cache_key"] == summary["cache_key"]
        assert again["optimum_weighted"] == summary["optimum_weighted"]


@pytest.mark.slow  # spawned workers (see above)
def test_workers_sign_with_the_default_key_this_process_made(tmp_path, monkeypatch):
    """No MARL_RESTORE_CACHE_KEY: the per-user key is made before the workers start, and they sign with it."""
    monkeypatch.setenv("MARL_RESTORE_FEEDERS", str(feeder_root()))  # the feeders as they are, not a new cache home
    monkeypatch.setenv("MARL_RESTORE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "home"))
    monkeypatch.delenv("MARL_RESTORE_CACHE_KEY")
    cfg = compose(["feeder=ieee13", "scenario=random", "optimum.method=milp", "optimum.milp.solver=scip"])
    parallel = fill_optima(cfg, [0, 1, 2], workers=2)
    assert (tmp_path / "home" / "marl_restore" / "optimum-cache.key").is_file()
    again = fill_optima(cfg, [0, 1, 2], workers=1)  # this process reads what the workers wrote
    assert [a["cached"] for a in again] == [True] * 3 and not any(p["cached"] for p in parallel)
    assert [a["optimum_state"] for a in again] == [p["optimum_state"] for p in parallel]


def test_workers_must_be_positive():
    cfg = compose(["feeder=ieee13"])
    with pytest.raises(ValueError, match="optimum.workers"):
        fill_optima(cfg, [None], workers=0)
