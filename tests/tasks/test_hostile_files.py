"""Parsing that cannot be bombed (issue 35): alias bombs, deep nesting, non-UTF-8 and oversized files
in every place a user hands the project a file are one ``error:`` line naming the file, exit 2."""

import json
import time

import pytest
import yaml

from marl_restore.errors import ConfigError
from marl_restore.grid import SpecError, load_spec
from marl_restore.grid.spec import spec_path
from marl_restore.safe_load import MAX_BYTES, UnreadableFile, load_json, load_yaml, parse_json, parse_yaml
from marl_restore.loops.checkpoint import CheckpointError, _manifest
from marl_restore.tasks.check import MAX_PLAN_STATES, read_plan
from marl_restore.tracking.runs import fetch_run

SPEC = spec_path("ieee13").read_text()
# 9 levels of 9 aliases: 9^9 = 387 million strings once anything walks it (a 1 KB file)
BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
    for p, c in zip("abcdefgh", "bcdefghi"))


def error_lines(proc) -> list[str]:
    return [line for line in proc.stderr.splitlines() if line.startswith("error:")]


def test_an_alias_bomb_in_a_spec_is_refused_at_once(tmp_path):
    path = tmp_path / "bomb.yaml"
    path.write_text(SPEC + "\n" + BOMB.replace("a: &a", "x_a: &a") + "description: *i\n")
    start = time.perf_counter()
    with pytest.raises(SpecError, match="aliases") as info:
        load_spec(path)
    assert time.perf_counter() - start < 1 and str(path) in str(info.value)


@pytest.mark.parametrize("text, message", [
    ("[" * 100_000 + "]" * 100_000, "nested deeper"),
    ("a:\n" + "".join("  " * i + "- \n" for i in range(1, 200)), "nested deeper"),
    ("name: [unclosed\n", "not valid YAML"),
    ("\tname: x\n", "not valid YAML"),
    ("a: !!python/object/apply:os.system [echo hi]\n", "not valid YAML"),
])
def test_yaml_failures_are_one_unreadable_file(text, message):
    with pytest.raises(UnreadableFile, match=message) as info:
        parse_yaml(text, "f.yaml")
    assert str(info.value).startswith("f.yaml: ") and "\n" not in str(info.value)


@pytest.mark.parametrize("text, message", [
    ("[" * 100_000 + "]" * 100_000, "nested"),
    ("[" * 40 + "]" * 40, "nested deeper"),
    ('{"a": [1, 2', "not valid JSON"),
])
def test_json_failures_are_one_unreadable_file(text, message):
    with pytest.raises(UnreadableFile, match=message):
        parse_json(text, "f.json")


def test_not_utf8_and_oversized_files_are_refused(tmp_path):
    latin = tmp_path / "latin.yaml"
    latin.write_bytes(SPEC.replace("IEEE 13-node", "IEEE 13-n\xf6de").encode("latin-1"))
    with pytest.raises(SpecError, match="not UTF-8"):
        load_spec(latin)
    big = tmp_path / "big.json"
    big.write_bytes(b"[" + b"0," * (MAX_BYTES // 2) + b"0]")
    with pytest.raises(UnreadableFile, match="larger than"):
        load_json(big)
    assert load_yaml(spec_path("ieee13"))["name"] == "ieee13"  # the bundled files read as ever


def test_a_plan_longer_than_the_bound_is_refused_before_any_solve(tmp_path):
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps([[0] * 9] * (MAX_PLAN_STATES + 1)))
    with pytest.raises(ConfigError, match=f"at most {MAX_PLAN_STATES}"):
        read_plan(str(plan), [f"b{i}" for i in range(9)])


@pytest.mark.parametrize("kind", ["deep plan", "alias bomb spec", "latin-1 spec"])
def test_cli_hostile_file_is_one_error_line_exit_2(tmp_path, marl_cli, kind):
    if kind == "deep plan":
        path = tmp_path / "plan.json"
        path.write_text("[" * 100_000 + "]" * 100_000)
        args = ["task=check", "feeder=ieee13", f"plan={path}"]
    else:
        path = tmp_path / "spec.yaml"
        if kind == "alias bomb spec":
            path.write_text(SPEC + "\n" + BOMB.replace("a: &a", "x_a: &a") + "description: *i\n")
        else:
            path.write_bytes(SPEC.replace("IEEE 13-node", "IEEE 13-n\xf6de").encode("latin-1"))
        args = ["task=optimum", f"feeder.spec={path}"]
    proc = marl_cli(tmp_path, *args)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    (line,) = error_lines(proc)
    assert str(path) in line


def test_run_directory_files_that_do_not_parse_are_one_error_line(tmp_path):
    run = tmp_path / "trained"
    (run / "policy").mkdir(parents=True)
    (run / "config.yaml").write_text("feeder: {spec: ieee13\n")
    (run / "results.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ConfigError) as info:
        fetch_run(str(run), "sqlite:///unused.db")
    assert str(run / "config.yaml") in str(info.value) and "not valid YAML" in str(info.value)
    (run / "config.yaml").write_text(yaml.safe_dump({"agent": {"hidden": [2_000_000, 2_000_000]}}))
    with pytest.raises(ConfigError, match=f"{run / 'config.yaml'}: agent.hidden"):
        fetch_run(str(run), "sqlite:///unused.db")
    (run / "config.yaml").write_text(yaml.safe_dump({"feeder": {"spec": "ieee13"}}))
    assert fetch_run(str(run), "sqlite:///unused.db").run_id is None  # the deep results.json: no run id, no crash


def test_a_deep_checkpoint_manifest_is_a_checkpoint_error(tmp_path):
    (tmp_path / "manifest.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(CheckpointError, match="manifest.json: nested"):
        _manifest(tmp_path)
