"""Optimum cache entries are signed (issue 35, finding 2 of its verification): the evidence checks prove an
entry's state is what it claims, not that it is the best, so an entry for a feasible but worse state with
every figure made to agree was believed as ``optimal``. Now an entry is believed only when its HMAC-SHA256
verifies under the reader's key (``MARL_RESTORE_CACHE_KEY``, else a per-user key file); real OpenDSS, real
files and keys in temporary folders."""

import json
import os
import secrets
import stat
import subprocess
import sys
import threading

import pytest

from marl_restore.errors import ConfigError
from marl_restore.optimum import believed_entry, optimum_summary, solve_optimum, write_entry
from marl_restore.optimum.cache import optimum_cache_dir
from marl_restore.optimum.evidence import entry_problem
from marl_restore.optimum.signature import FIELD, KEY_ENV, cache_secret


def make_key(path, mode=0o600, data=None):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(secrets.token_bytes(32) if data is None else data)
    path.chmod(mode)
    return path


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache of the test's own, signed with a key of its own."""
    monkeypatch.setenv("MARL_RESTORE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv(KEY_ENV, str(make_key(tmp_path / "mine" / "key")))
    return tmp_path / "cache" / "optimum"


@pytest.fixture
def grid(shared_grid):
    return shared_grid("ieee13")


def solved(grid, cache):
    """The optimum solved into the empty cache: (its summary, its entry's path, the entry as on disk)."""
    truth = solve_optimum(grid)
    assert not truth["cached"] and truth["status"] == "optimal"
    (path,) = cache.glob("*.json")
    return truth, path, json.loads(path.read_text())


def forged_worse(grid, entry):
    """The entry for the optimum with one closed breaker opened (a feasible state serving less), every
    figure recomputed from its fresh solve, its bound its own value, status optimal."""
    for i, closed in enumerate(entry["optimum_state"]):
        state = list(entry["optimum_state"])
        state[i] = 0
        result = grid.evaluate_fresh(state)
        if closed and result.feasible:
            break
    else:
        raise AssertionError("no closed breaker of the optimum opens to a feasible state")
    found = {"best": result, "method": entry["method"], "status": "optimal",
             "upper_bound_weighted": result.restored_weighted}
    summary = {k: v for k, v in entry.items() if k != FIELD}
    forged = json.loads(json.dumps({**summary, **optimum_summary(grid, found)}))
    assert forged["optimum_weighted"] < entry["optimum_weighted"] and forged["optimum_state"] == state
    return forged


def test_a_forged_worse_entry_signed_with_another_key_is_not_believed(cache, grid, tmp_path, capsys):
    truth, path, entry = solved(grid, cache)
    forged = forged_worse(grid, entry)
    # the evidence checks alone believe it: the state is feasible and worth what the entry says
    assert entry_problem(grid, forged)[0] is None and believed_entry(grid, forged, path) == forged
    write_entry(path, forged, make_key(tmp_path / "attacker" / "key").read_bytes())
    capsys.readouterr()
    again = solve_optimum(grid)
    err = capsys.readouterr().err
    assert err.count("not believed (its signature does not verify") == 1 and str(path) in err, err
    assert not again["cached"] and again["status"] == "optimal"
    assert again["optimum_state"] == truth["optimum_state"] and again["optimum_weighted"] == truth["optimum_weighted"]
    assert json.loads(path.read_text())["optimum_state"] == truth["optimum_state"]  # rewritten, signed with mine
    assert solve_optimum(grid)["cached"]


def test_an_unsigned_entry_is_not_believed_and_is_rewritten_signed(cache, grid, capsys):
    truth, path, entry = solved(grid, cache)
    path.write_text(json.dumps({k: v for k, v in entry.items() if k != FIELD}, indent=2))  # as before signing
    capsys.readouterr()
    again = solve_optimum(grid)
    err = capsys.readouterr().err
    assert err.count("not believed (it is not signed") == 1 and str(path) in err, err
    assert not again["cached"] and again["optimum_state"] == truth["optimum_state"]
    assert json.loads(path.read_text())[FIELD].startswith("hmac-sha256:")
    assert solve_optimum(grid)["cached"]


def test_an_entry_signed_with_the_same_key_is_returned_exactly_as_written(cache, grid):
    truth, path, entry = solved(grid, cache)
    written = {**{k: v for k, v in entry.items() if k != FIELD}, "seconds": 12.345678901234567}
    write_entry(path, written)  # the reader's own key (what a teammate's run writes)
    again = solve_optimum(grid)
    assert again == {**written, "cached": True}
    assert {**again, "cached": False, "seconds": truth["seconds"]} == truth  # to the bit, the signature taken off


@pytest.mark.parametrize("where", ["content", "signature"])
def test_a_tampered_byte_breaks_the_signature(cache, grid, where, capsys):
    truth, path, entry = solved(grid, cache)
    text = path.read_text()
    # a byte the evidence checks cannot see: a digit of the solve's seconds, or of the signature itself
    at = text.index('"seconds": ') + len('"seconds": ') if where == "content" else \
        text.index(entry[FIELD]) + len("hmac-sha256:")
    assert text[at].isdigit() or text[at] in "abcdef"
    path.write_text(text[:at] + ("7" if text[at] != "7" else "8") + text[at + 1:])
    capsys.readouterr()
    again = solve_optimum(grid)
    assert capsys.readouterr().err.count("not believed (its signature does not verify") == 1
    assert not again["cached"] and again["optimum_state"] == truth["optimum_state"]


def test_a_shared_key_file_shares_entries_and_another_key_does_not(cache, grid, tmp_path, monkeypatch, capsys):
    team = make_key(tmp_path / "team" / "key", 0o640)  # the team's one key, readable by its group
    (tmp_path / "bob").mkdir()
    (tmp_path / "bob" / "key").symlink_to(team)  # another setting of the variable, the same file
    monkeypatch.setenv(KEY_ENV, str(team))
    alice = solve_optimum(grid)
    monkeypatch.setenv(KEY_ENV, str(tmp_path / "bob" / "key"))
    bob = solve_optimum(grid)
    assert not alice["cached"] and bob == {**alice, "cached": True}
    monkeypatch.setenv(KEY_ENV, str(make_key(tmp_path / "carol" / "key")))  # not in the team
    capsys.readouterr()
    carol = solve_optimum(grid)
    assert not carol["cached"] and carol["optimum_state"] == alice["optimum_state"]
    assert capsys.readouterr().err.count("signed with another key") == 1
    monkeypatch.setenv(KEY_ENV, str(team))  # carol's rewrite is not the team's either
    assert not solve_optimum(grid)["cached"]


def test_the_default_key_is_made_once_mode_0600_in_the_user_cache_home(cache, grid, tmp_path, monkeypatch):
    monkeypatch.delenv(KEY_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "home-cache"))  # the grid's feeders are already read
    old = os.umask(0)
    try:
        first = solve_optimum(grid)
    finally:
        os.umask(old)
    key = tmp_path / "home-cache" / "marl_restore" / "optimum-cache.key"
    assert stat.S_IMODE(key.stat().st_mode) == 0o600 and len(key.read_bytes()) == 32
    assert optimum_cache_dir() not in key.parents  # not in the (shared) cache folder
    data = key.read_bytes()
    assert not first["cached"] and solve_optimum(grid)["cached"] and key.read_bytes() == data


def test_processes_starting_together_make_one_default_key(tmp_path, monkeypatch):
    monkeypatch.delenv(KEY_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    keys, barrier = [], threading.Barrier(8)

    def read():
        barrier.wait()
        keys.append(cache_secret())

    threads = [threading.Thread(target=read) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(keys) == 8 and len(set(keys)) == 1
    assert [p.name for p in (tmp_path / "marl_restore").iterdir()] == ["optimum-cache.key"]  # no temporary left


def bad_key(tmp_path, case):
    path = tmp_path / "keys" / "key"
    path.parent.mkdir()
    if case == "missing":
        return path
    if case == "directory":
        path.mkdir()
        return path
    if case == "fifo":
        os.mkfifo(path, 0o600)
        return path
    data, mode = {"empty": (b"", 0o600), "short": (b"0123456789", 0o600), "too long": (bytes(8192), 0o600),
                  "group-writable": (None, 0o660), "other-writable": (None, 0o602),
                  "other-readable": (None, 0o644), "unreadable": (None, 0o000)}[case]
    return make_key(path, mode, data)


@pytest.mark.parametrize("case, says", [
    ("missing", "does not exist"), ("directory", "not a regular file"), ("fifo", "not a regular file"),
    ("empty", "is empty"), ("short", "holds 10 bytes"), ("too long", "not a key file"),
    ("group-writable", "writable by its group or others"), ("other-writable", "writable by its group or others"),
    ("other-readable", "readable by others"),
    pytest.param("unreadable", "cannot read", marks=pytest.mark.skipif(os.geteuid() == 0, reason="root reads it"))])
def test_a_bad_key_file_is_a_config_error_naming_it_before_any_solve(cache, grid, tmp_path, monkeypatch, case, says):
    path = bad_key(tmp_path, case)
    monkeypatch.setenv(KEY_ENV, str(path))
    with pytest.raises(ConfigError, match=says) as info:
        solve_optimum(grid)
    assert str(path) in str(info.value) and KEY_ENV in str(info.value) and "\n" not in str(info.value)
    assert not cache.exists() or not list(cache.iterdir())  # nothing solved into the cache
    assert not solve_optimum(grid, use_cache=False)["cached"]  # without the cache no key is needed


@pytest.mark.parametrize("case, says", [("home a file", "cannot read"), ("dangling link", "cannot create")])
def test_a_default_key_that_cannot_be_made_is_a_config_error(cache, grid, tmp_path, monkeypatch, case, says):
    monkeypatch.delenv(KEY_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "home"))
    key = tmp_path / "home" / "marl_restore" / "optimum-cache.key"
    if case == "home a file":
        (tmp_path / "home").write_text("")
    else:
        key.parent.mkdir(parents=True)
        key.symlink_to(tmp_path / "nowhere")
    with pytest.raises(ConfigError, match=f"{says} optimum cache key {key} .*set {KEY_ENV} to a key file"):
        solve_optimum(grid)


def test_a_bad_key_file_on_the_command_line_is_one_error_line(tmp_path):
    key = make_key(tmp_path / "key", 0o660)
    env = {**os.environ, "MARL_RESTORE_CACHE": str(tmp_path / "cache"), KEY_ENV: str(key)}
    proc = subprocess.run([sys.executable, "-m", "marl_restore", "task=optimum", f"hydra.run.dir={tmp_path}/run"],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: optimum cache key {key} ({KEY_ENV}) is writable"), lines
    assert not (tmp_path / "cache").exists()
