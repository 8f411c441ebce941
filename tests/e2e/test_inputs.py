"""Bad input gets a one-line error naming the file and the key, and a non-zero exit."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from marl_restore.grid import FeederError, RestorationGrid, SpecError, ensure_feeder, load_spec
from marl_restore.grid.spec import spec_path

BASE = yaml.safe_load(spec_path("ieee13").read_text())


def write_variant(tmp_path: Path, edit) -> Path:
    data = yaml.safe_load(yaml.safe_dump(BASE))
    edit(data)
    path = tmp_path / "variant.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def set_key(data, key, value):
    data[key] = value


CASES = {
    "wrong top-level key": (lambda d: set_key(d, "microgirds", []), "unknown key 'microgirds'"),
    "wrong breaker key": (lambda d: d["microgrids"][0]["breakers"][0].update(lods=["646"]), "unknown key 'lods'"),
    "unknown load": (lambda d: d["microgrids"][0]["breakers"][0].update(loads=["nope"]), "unknown load 'nope'"),
    "unknown line": (lambda d: d["microgrids"][0]["breakers"][0].update(line="Line.nope"), "unknown line 'line.nope'"),
    "unknown outage element": (lambda d: set_key(d, "outage", ["Line.nope"]), "outage[0]: unknown element"),
    "DER on a missing bus": (lambda d: d["ders"][0].update(bus="999"), "ders.pv1.bus: unknown bus '999'"),
    "breaker in two microgrids": (
        lambda d: d["microgrids"][1]["breakers"].append({"name": "cb646", "loads": ["646"]}),
        "breaker 'cb646' is already in microgrid 'mg1'"),
    "bad coupling mode": (lambda d: d["coupling"].update(mode="meshed"), "coupling.mode: 'meshed'"),
    "inverted voltage band": (lambda d: d["limits"].update(voltage_pu=[1.05, 0.95]), "limits.voltage_pu"),
    "unknown DER in a microgrid": (lambda d: d["microgrids"][0].update(ders=["pv9"]), "unknown DER 'pv9'"),
    "negative kW": (lambda d: d["ders"][0].update(kw=-5), "ders[0].kw: must be > 0, got -5"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_spec_names_file_and_key(tmp_path, case):
    edit, expected = CASES[case]
    path = write_variant(tmp_path, edit)
    with pytest.raises(SpecError) as info:
        RestorationGrid(load_spec(path))
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message and expected in message


def test_invalid_yaml_is_one_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("name: [unclosed\n")
    with pytest.raises(SpecError, match="not valid YAML"):
        load_spec(path)


def run_cli(*args, env=None, cwd=None):
    return subprocess.run([sys.executable, "-m", "marl_restore", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, cwd=cwd, timeout=300)


def test_cli_bad_spec_exits_nonzero_with_one_line(tmp_path):
    path = write_variant(tmp_path, lambda d: d["ders"][0].update(bus="999"))
    proc = run_cli("task=optimum", f"feeder.spec={path}", f"hydra.run.dir={tmp_path}/run", cwd=tmp_path)
    assert proc.returncode == 2
    error_lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(error_lines) == 1 and str(path) in error_lines[0] and "ders.pv1.bus" in error_lines[0]
    assert "Traceback" not in proc.stderr


def test_bad_weights_mode_is_one_error_line(tmp_path):
    with pytest.raises(SpecError, match="weights: 'bogus' is not one of"):
        RestorationGrid("ieee13", weights="bogus")
    proc = run_cli("task=optimum", "feeder.weights=bogus", f"hydra.run.dir={tmp_path}/run", cwd=tmp_path)
    error_lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert proc.returncode == 2 and len(error_lines) == 1 and "feeder.weights: 'bogus'" in error_lines[0]
    assert "Traceback" not in proc.stderr


def test_cli_unknown_task(tmp_path):
    proc = run_cli("task=nope", f"hydra.run.dir={tmp_path}/run", cwd=tmp_path)
    assert proc.returncode == 2 and "task: unknown task 'nope'" in proc.stderr


def test_no_index_and_no_cache_says_how_to_point_at_a_local_copy(tmp_path):
    env = {"XDG_CACHE_HOME": str(tmp_path / "xdg"), "MARL_RESTORE_FEEDERS": "", "PIP_NO_INDEX": "1", "PIP_FIND_LINKS": ""}
    proc = run_cli("task=fetch_feeders", f"hydra.run.dir={tmp_path}/run", env=env, cwd=tmp_path)
    assert proc.returncode == 2
    assert "MARL_RESTORE_FEEDERS" in proc.stderr and "feeders.root" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_corrupt_feeder_file_is_named(tmp_path):
    source = ensure_feeder("13Bus").parent
    shutil.copytree(source / "13Bus", tmp_path / "13Bus")
    target = tmp_path / "13Bus" / "IEEE13Nodeckt.dss"
    target.write_text(target.read_text() + "\n! tampered\n")
    with pytest.raises(FeederError, match="IEEE13Nodeckt.dss does not match"):
        ensure_feeder("13Bus", tmp_path)
    # A user's own copy is accepted when verification is switched off.
    assert ensure_feeder("13Bus", tmp_path, verify_files=False) == tmp_path / "13Bus"


def test_load_model_is_read_from_the_spec(tmp_path):
    stock = load_spec(write_variant(tmp_path, lambda d: set_key(d, "load_model", "stock")))
    assert stock.load_model == "stock" and load_spec("ieee13").load_model == "constant_power"
    with pytest.raises(SpecError, match="load_model: 'zip'"):
        load_spec(write_variant(tmp_path, lambda d: set_key(d, "load_model", "zip")))


def test_a_new_switch_named_like_a_stock_line_is_refused(tmp_path):
    data = yaml.safe_load(spec_path("ieee13").read_text())
    data["microgrids"][0]["breakers"][0]["name"] = "632645"  # the stock Line.632645
    path = tmp_path / "renamed.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(SpecError, match="breakers.632645.name: a new switch may not take the name"):
        RestorationGrid(load_spec(path))
