"""Optimum cache: keyed on the spec, the feeder files on disk, the limits, the method's options and the
code versions; written atomically; a damaged entry is solved again."""

import json
import shutil
import subprocess
import sys
import threading
import time

import pytest
import yaml

from marl_restore.grid import FeederError, RestorationGrid, ensure_feeder
from marl_restore.grid.feeders import CASE_FIXES, read_manifest, sha256
from marl_restore.grid.spec import spec_path
from marl_restore.optimum import ENTRY_KEYS, feeder_file_digests, read_entry, solve_optimum, write_entry

LOAD_634A = "New Load.634a Bus1=634.1     Phases=1 Conn=Wye  Model=1 kV=0.277  kW=160 "  # in the optimum


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("MARL_RESTORE_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache" / "optimum"


def copy_13bus(tmp_path):
    root = tmp_path / "feeders"
    shutil.copytree(ensure_feeder("13Bus"), root / "13Bus")
    return root


def test_same_inputs_hit_and_a_milp_option_misses(cache):
    grid = RestorationGrid("ieee13")
    first = solve_optimum(grid, method="milp")
    again = solve_optimum(RestorationGrid("ieee13"), method="milp", milp={"time_limit": 900})  # = the default
    assert not first["cached"] and again["cached"] and again["cache_key"] == first["cache_key"]
    assert again["optimum_state"] == first["optimum_state"]
    other = solve_optimum(grid, method="milp", milp={"max_rounds": 50})
    assert not other["cached"] and other["cache_key"] != first["cache_key"]
    # enumeration is exact: MILP options do not split its entry
    assert not solve_optimum(grid, method="enumeration", milp={"max_rounds": 50})["cached"]
    assert solve_optimum(grid, method="enumeration")["cached"]
    assert len(list(cache.glob("*.json"))) == 3


def test_a_limit_in_a_spec_copy_misses_and_a_verbatim_copy_hits(cache, tmp_path):
    text = spec_path("ieee13").read_text()
    verbatim = tmp_path / "verbatim.yaml"
    verbatim.write_text(text)
    data = yaml.safe_load(text)
    data["limits"]["voltage_pu"] = [0.95, 1.06]
    band = tmp_path / "band.yaml"
    band.write_text(yaml.safe_dump(data))
    stock = solve_optimum(RestorationGrid("ieee13"))
    assert solve_optimum(RestorationGrid(verbatim))["cache_key"] == stock["cache_key"]  # content, not path
    wide = solve_optimum(RestorationGrid(band))
    assert not wide["cached"] and wide["cache_key"] != stock["cache_key"]
    assert wide["limits"]["voltage_pu"] == [0.95, 1.06]


def test_an_edited_feeder_copy_is_solved_again(cache, tmp_path):
    root = copy_13bus(tmp_path)
    stock = solve_optimum(RestorationGrid("ieee13"))
    copy = solve_optimum(RestorationGrid("ieee13", feeders_root=str(root), verify_feeders=False))
    assert copy["cached"] and copy["cache_key"] == stock["cache_key"]  # the same bytes elsewhere
    master = root / "13Bus" / "IEEE13Nodeckt.dss"
    assert LOAD_634A in master.read_text()
    master.write_text(master.read_text().replace(LOAD_634A, LOAD_634A.replace("kW=160", "kW=1160")))
    edited = solve_optimum(RestorationGrid("ieee13", feeders_root=str(root), verify_feeders=False))
    assert not edited["cached"] and edited["cache_key"] != stock["cache_key"]
    assert edited["optimum_rated_kw"] != stock["optimum_rated_kw"]
    # the case-fix copy OpenDSS reads is hashed too
    linecodes = root / "13Bus" / "IEEELineCodes.dss"
    linecodes.write_text(linecodes.read_text() + "\n! edited\n")
    again = solve_optimum(RestorationGrid("ieee13", feeders_root=str(root), verify_feeders=False))
    assert not again["cached"] and again["cache_key"] != edited["cache_key"]


def test_the_key_hashes_the_files_opendss_reads(tmp_path):
    digests = feeder_file_digests(RestorationGrid("ieee13", feeders_root=str(copy_13bus(tmp_path))))
    assert set(digests) == {"13Bus/IEEE13Node_BusXY.csv", "13Bus/IEEE13Nodeckt.dss", "13Bus/IEEELineCodes.DSS",
                            "13Bus/IEEELineCodes.dss"}
    assert digests == {rel: read_manifest()[rel] for rel in digests}


@pytest.mark.parametrize("damage", ["truncated", "garbage", "not a dict", "other key", "missing key"])
def test_a_damaged_entry_is_solved_again(cache, damage, capsys):
    grid = RestorationGrid("ieee13")
    first = solve_optimum(grid)
    (path,) = cache.glob("*.json")
    text = path.read_text()
    entry = json.loads(text)
    path.write_bytes({
        "truncated": text[: len(text) // 2].encode(),
        "garbage": b"\x00\xff\xfe\x80 not json",
        "not a dict": b"[1, 2, 3]",
        "other key": json.dumps({**entry, "cache_key": "0" * 64}).encode(),
        "missing key": json.dumps({k: v for k, v in entry.items() if k != "optimum_state"}).encode(),
    }[damage])
    again = solve_optimum(grid)
    assert not again["cached"] and again["optimum_state"] == first["optimum_state"]
    assert "solving again" in capsys.readouterr().err
    assert read_entry(path, first["cache_key"]) is not None and solve_optimum(grid)["cached"]


def test_parallel_writers_of_one_key_never_leave_a_partial_entry(tmp_path):
    path = tmp_path / "entry.json"
    entries = [{**dict.fromkeys(ENTRY_KEYS, 0), "cache_key": "k", "writer": w, "payload": list(range(5000))}
               for w in range(2)]
    write_entry(path, entries[0])
    stop = threading.Event()

    def write(entry):
        while not stop.is_set():
            write_entry(path, entry)

    writers = [threading.Thread(target=write, args=(e,)) for e in entries]
    for t in writers:
        t.start()
    seen, deadline = [], time.monotonic() + 30
    try:  # read until both writers' entries were seen (at least 200 reads): each read must be whole
        while len(seen) < 200 or ({e["writer"] for e in seen if e} != {0, 1} and time.monotonic() < deadline):
            seen.append(read_entry(path, "k"))
    finally:
        stop.set()
        for t in writers:
            t.join()
    assert all(e is not None and e["payload"] == entries[0]["payload"] for e in seen)
    assert {e["writer"] for e in seen} == {0, 1}
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left


@pytest.mark.slow  # two process starts
def test_results_json_says_cached_and_the_key(cache, tmp_path):
    results = []
    for run in range(2):
        proc = subprocess.run([sys.executable, "-m", "marl_restore", "task=optimum", f"hydra.run.dir={tmp_path}/{run}"],
                              capture_output=True, text=True, cwd=tmp_path, timeout=300)
        assert proc.returncode == 0, proc.stderr
        results.append(json.loads((tmp_path / str(run) / "results.json").read_text()))
    assert [r["cached"] for r in results] == [False, True]
    assert results[0]["cache_key"] == results[1]["cache_key"] and len(results[0]["cache_key"]) == 64


def test_manifest_covers_the_case_fix_copy(tmp_path):
    manifest = read_manifest()
    assert "13Bus/IEEELineCodes.dss" in CASE_FIXES
    for wanted, stock in CASE_FIXES.items():
        assert manifest[wanted] == manifest[stock]
    root = copy_13bus(tmp_path)
    linecodes = root / "13Bus" / "IEEELineCodes.dss"
    linecodes.write_text(linecodes.read_text() + "\n! edited\n")
    with pytest.raises(FeederError, match="IEEELineCodes.dss does not match"):
        ensure_feeder("13Bus", root)
    linecodes.unlink()  # a missing copy is made again from the stock file, then verified
    assert ensure_feeder("13Bus", root) == root / "13Bus"
    assert sha256(linecodes) == manifest["13Bus/IEEELineCodes.dss"]
