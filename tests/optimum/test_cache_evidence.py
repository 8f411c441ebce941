"""An optimum cache entry is evidence, not truth (issue 35): a poisoned entry with the right key was
returned as ``optimal``. Now its state is solved fresh and its value recomputed before it is used: the
second line of defence, behind the entry's signature (test_cache_signature.py), so these poisons are
signed with the reader's key."""

import json
import os

import pytest

from marl_restore.grid import RestorationGrid
from marl_restore.optimum import solve_optimum, write_entry
from marl_restore.optimum.signature import FIELD


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("MARL_RESTORE_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache" / "optimum"


@pytest.fixture(scope="module")
def grid():
    return RestorationGrid("ieee13")


def poison(path, **fields):
    """The entry with ``fields`` changed, signed again with the reader's key: what the evidence checks stop
    when the signature does not (an entry from a trusted writer's bug, or from a key holder; the signature
    itself is tests/optimum/test_cache_signature.py's)."""
    entry = json.loads(path.read_text())
    del entry[FIELD]
    write_entry(path, {**entry, **fields})


POISONS = {
    "value raised": {"optimum_weighted": 99999.0, "upper_bound_weighted": 99999.0},
    "infeasible state, claimed value": {"optimum_state": [1] * 9},
    "suboptimal state, optimum's value": {"optimum_state": [0] * 9},
    "status says infeasible": {"status": "infeasible"},
    "feasible not a bool": {"feasible": "yes"},
    "unknown status": {"status": "proven"},
    "value not a number": {"optimum_weighted": "16368"},
    "value NaN": {"optimum_weighted": float("nan")},
    "state of the wrong length": {"optimum_state": [1, 0]},
    "state of booleans": {"optimum_state": [True] * 9},
    "bound below the answer": {"upper_bound_weighted": 1.0},
}


@pytest.mark.parametrize("case", sorted(POISONS))
def test_a_poisoned_entry_is_discarded_with_one_warning_and_solved_again(cache, grid, case, capsys):
    truth = solve_optimum(grid)
    (path,) = cache.glob("*.json")
    poison(path, **POISONS[case])
    capsys.readouterr()
    again = solve_optimum(grid)
    err = capsys.readouterr().err
    assert not again["cached"] and err.count("not believed") == 1 and str(path) in err, err
    assert again["optimum_weighted"] == pytest.approx(truth["optimum_weighted"])
    assert again["optimum_state"] == truth["optimum_state"] and again["status"] == "optimal"
    assert json.loads(path.read_text())["optimum_weighted"] == pytest.approx(truth["optimum_weighted"])
    assert solve_optimum(grid)["cached"]  # the rewritten entry is believed


@pytest.mark.parametrize("field, value", [("restored_weighted", 99999.0), ("closed_breakers", ["everything"]),
                                          ("optimum_pct_of_generation", 100.0), ("optimum_kw", 1.0),
                                          ("der_kw", {"pv1": 0.0})])
def test_a_shown_figure_that_disagrees_with_the_state_is_not_believed(cache, grid, field, value, capsys):
    truth = solve_optimum(grid)
    (path,) = cache.glob("*.json")
    poison(path, **{field: value})
    capsys.readouterr()
    again = solve_optimum(grid)
    assert not again["cached"] and again[field] == truth[field]
    assert capsys.readouterr().err.count(f"not believed ({field} ") == 1
    assert solve_optimum(grid)["cached"]  # the rewritten entry is believed


def test_a_believed_entry_is_returned_to_the_bit(cache, grid):
    truth = solve_optimum(grid)
    again = solve_optimum(grid)
    assert again["cached"] and {**again, "cached": False} == truth


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_entries_follow_the_umask(cache, grid, umask, mode):
    old = os.umask(umask)
    try:
        solve_optimum(grid)
    finally:
        os.umask(old)
    (path,) = cache.glob("*.json")
    assert path.stat().st_mode & 0o777 == mode
    assert not list(cache.glob(".*.tmp"))
