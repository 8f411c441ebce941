"""task=freeze and task=evaluate scoring switching sequences against its file: real OpenDSS, real sqlite
MLflow, IEEE13's first 5 test scenarios of seed 11 (task=evaluate's tests use the same, so the optima are
solved once per session)."""

import json
from pathlib import Path

import pytest

from marl_restore.config import compose
from marl_restore.env import sampler
from marl_restore.errors import ConfigError
from marl_restore.grid.scenario import draw_scenario
from marl_restore.optimum.cache import OPTIMUM_MODEL_VERSION
from marl_restore.policies import GREEDY_PLANS
from marl_restore.tasks.check import MAX_PLAN_STATES
from marl_restore.tasks.evaluate import evaluate_task
from marl_restore.tasks.freeze import freeze_task
from marl_restore.tasks.frozen import FORMAT, FORMAT_VERSION, read_frozen, read_plans, spec_digest

SET = ("scenario=random", "scenarios.count=5", "scenarios.seed=11")


@pytest.fixture(scope="module")
def frozen(tmp_path_factory) -> Path:
    """The frozen file task=freeze writes for SET (in-process: into the working directory)."""
    folder = tmp_path_factory.mktemp("frozen")
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(folder)
        out = freeze_task(compose(["task=freeze", *SET]))
    path = folder / "ieee13_test_seed11_n5.json"
    assert out["file"] == str(path) and out["statuses"] == {"optimal": 5}
    return path


def frozen_data(frozen: Path) -> dict:
    return json.loads(frozen.read_text())


def scored(frozen: Path, plans: dict, tmp_path: Path, name: str = "method") -> dict:
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(plans))
    return evaluate_task(compose(["task=evaluate", "policy=plans", f"evaluate.frozen={frozen}", f"evaluate.plans={path}"]))


def test_the_frozen_file_holds_the_scenarios_by_name_and_the_optima_task_evaluate_scores_against(
        frozen, tmp_path, monkeypatch, shared_grid):
    monkeypatch.chdir(tmp_path)
    data, grid = frozen_data(frozen), shared_grid("ieee13")
    assert (data["format"], data["format_version"], data["optimum"]["model_version"]) == (FORMAT, FORMAT_VERSION,
                                                                                           OPTIMUM_MODEL_VERSION)
    assert data["feeder"]["spec"] == "ieee13" and data["feeder"]["spec_digest"] == spec_digest(grid)["spec_digest"]
    assert (data["split"], data["seed"], data["count"]) == ("test", 11, 5)
    milp = evaluate_task(compose(["task=evaluate", "policy=milp", *SET]))
    draws = sampler(compose(list(SET)), "test", 11)
    for i, (entry, row) in enumerate(zip(data["scenarios"], milp["per_scenario"], strict=True)):
        optimum = entry["optimum"]
        assert entry["name"] == row["scenario"] == f"test-{i}" and row["gap"] == pytest.approx(0, abs=1e-12)
        assert (optimum["status"], optimum["optimum_weighted"], optimum["upper_bound_weighted"]) == (
            row["optimum_status"], row["optimum_weighted"], row["upper_bound_weighted"])
        assert optimum["solver"] == optimum["method"] == "enumeration"  # 2^9 states
        scenario, definition = draw_scenario(grid, draws, i), entry["definition"]  # names rebuild the scenario
        assert tuple(definition["der_available"][d] for d in grid.der_names) == scenario.der_available
        assert tuple(definition["load_scale"][n] for n in grid.load_names) == scenario.load_scale
        assert tuple(definition["load_weight"][n] for n in grid.load_names) == scenario.weights
        assert {grid.breaker_names.index(b) for b in definition["stuck_open"]} == scenario.stuck_open
        behind = {grid.breaker_names.index(f["behind_breaker"]) for f in definition["faulted"]}
        assert {grid.breaker_sections[b][1] for b in behind} == scenario.faulted
        state = [int(b in optimum["closed_breakers"]) for b in grid.breaker_names]
        assert grid.evaluate_fresh(state).restored_weighted == pytest.approx(optimum["optimum_weighted"], rel=1e-12)
    definitions = [e["definition"] for e in data["scenarios"]]
    assert any(d["stuck_open"] for d in definitions) and any(d["faulted"] for d in definitions)  # names, not indices


def test_the_optimal_states_as_one_step_plans_score_gap_zero_in_an_evaluation_run(frozen, tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient

    monkeypatch.chdir(tmp_path)
    data = frozen_data(frozen)
    out = scored(frozen, {e["name"]: [e["optimum"]["closed_breakers"]] for e in data["scenarios"]}, tmp_path, "optimal")
    assert (out["policy_kind"], out["scenarios"], out["split"], out["seed"], out["scenario_kind"]) == (
        "plans", 5, "test", 11, "random")  # the file's set, not the command's (scenario=fixed)
    assert [r["scenario"] for r in out["per_scenario"]] == [e["name"] for e in data["scenarios"]]
    for row in out["per_scenario"]:
        assert row["gap"] == pytest.approx(0, abs=1e-12) and (row["steps"], row["rejected"]) == (1, 0)
    assert out["worst_gap"] == pytest.approx(0, abs=1e-12) and out["violations"] == 0
    assert len((tmp_path / "scenarios.csv").read_text().splitlines()) == 6
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    run = client.get_run(out["mlflow_run_id"])
    assert run.data.tags["policy_kind"] == "plans" and run.data.params["policy"] == "plans:optimal"
    assert run.info.run_name == "plans optimal" and run.data.params["evaluate.frozen"] == str(frozen)
    assert run.data.metrics["evaluate/mean_gap"] == pytest.approx(0, abs=1e-12)
    assert {"scenarios.csv", "gap_distribution.png"} <= {f.path for f in client.list_artifacts(run.info.run_id)}


def test_greedy_sequences_from_a_file_restore_what_policy_greedy_restores(frozen, tmp_path, monkeypatch, shared_grid):
    """Half the sequences as 0/1 states, half as closed breaker names; the greedy itself on the frozen set too."""
    monkeypatch.chdir(tmp_path)
    grid = shared_grid("ieee13")
    plans = {}
    for k, scenario in enumerate(read_frozen(str(frozen), grid, compose(["task=evaluate"])).scenarios):
        grid.set_scenario(scenario)
        states = GREEDY_PLANS["greedy"](grid)["sequence"]
        plans[scenario.name] = [list(s) if k % 2 else [b for b, on in zip(grid.breaker_names, s) if on] for s in states]
    assert any(len(p) > 1 for p in plans.values())
    out = scored(frozen, plans, tmp_path, "greedy_sequences")
    greedy = evaluate_task(compose(["task=evaluate", "policy=greedy", *SET]))
    on_frozen = evaluate_task(compose(["task=evaluate", "policy=greedy", f"evaluate.frozen={frozen}"]))
    for row, ours, theirs in zip(out["per_scenario"], greedy["per_scenario"], on_frozen["per_scenario"], strict=True):
        assert row["scenario"] == ours["scenario"] == theirs["scenario"]
        assert row["restored_weighted"] == ours["restored_weighted"] == theirs["restored_weighted"]
        assert row["optimum_weighted"] == ours["optimum_weighted"] and row["steps"] == ours["steps"]
        assert row["rejected"] == 0


def test_an_infeasible_state_of_a_plan_is_rejected_and_skipped(frozen, tmp_path, monkeypatch, shared_grid):
    monkeypatch.chdir(tmp_path)
    grid, data = shared_grid("ieee13"), frozen_data(frozen)
    every = [1] * len(grid.breaker_names)
    for scenario in read_frozen(str(frozen), grid, compose(["task=evaluate"])).scenarios[:2]:
        grid.set_scenario(scenario)
        assert not grid.evaluate_fresh(every).feasible  # every breaker closed overloads the DERs
    (first, second), rest = [e["optimum"]["closed_breakers"] for e in data["scenarios"][:2]], data["scenarios"][2:]
    out = scored(frozen, {"test-0": [every, first], "test-1": [second, every], **{e["name"]: [] for e in rest}}, tmp_path)
    rows = out["per_scenario"]
    for row in rows[:2]:  # before or after the optimal state: refused, not switched to
        assert (row["steps"], row["rejected"], row["violations"]) == (2, 1, 0)
        assert row["restored_weighted"] == pytest.approx(row["optimum_weighted"], rel=1e-12)
    for row in rows[2:]:  # nothing switched: the post-outage state (IEEE13's cores hold no load)
        assert (row["steps"], row["rejected"], row["restored_weighted"], row["gap"]) == (0, 0, 0.0, 1.0)
    assert out["rejected"] == 2


def edited(frozen: Path, tmp_path: Path, edit) -> Path:
    data = frozen_data(frozen)
    edit(data)
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(data))
    return path


def bump_optimum(data: dict) -> None:
    data["scenarios"][3]["optimum"]["optimum_weighted"] += 1.0


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(format_version=FORMAT_VERSION + 1), f"format_version {FORMAT_VERSION + 1}, this code reads"),
    (lambda d: d["optimum"].update(model_version=OPTIMUM_MODEL_VERSION - 1),
     f"optimum.model_version {OPTIMUM_MODEL_VERSION - 1}, this code's is {OPTIMUM_MODEL_VERSION}"),
    (lambda d: d["scenarios"][2]["definition"]["load_scale"].update({"671": 1.5}),
     "scenarios[2].definition.load_scale.671: 1.5 in the file"),
    (lambda d: d["scenarios"][4]["definition"].update(stuck_open=["cb646"]), "scenarios[4].definition.stuck_open"),
    (bump_optimum, "scenarios[3].optimum: optimum_weighted"),
])
def test_a_frozen_file_that_is_not_this_codes_set_is_one_error_line(frozen, tmp_path, shared_grid, edit, message):
    path = edited(frozen, tmp_path, edit)
    with pytest.raises(ConfigError) as err:
        read_frozen(str(path), shared_grid("ieee13"), compose(["task=evaluate"]))
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value) and "\n" not in str(err.value)


def test_a_frozen_file_of_another_case_is_refused_before_any_scenario(frozen, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match="feeder.spec_digest .* coupling isolated") as err:
        evaluate_task(compose(["task=evaluate", "policy=greedy", "feeder.coupling=isolated", f"evaluate.frozen={frozen}"]))
    assert str(err.value).startswith(f"{frozen}: ") and "\n" not in str(err.value)
    assert not (tmp_path / "scenarios.csv").exists()


@pytest.mark.parametrize("plans, message", [
    ({"test-0": [], "test-1": [], "test-2": [], "test-4": []}, "no sequence for scenario 'test-3' (1 of"),
    ({**{f"test-{i}": [] for i in range(5)}, "test-9": []}, "scenario 'test-9' is not in the frozen set"),
    ({**{f"test-{i}": [] for i in range(5)}, "test-2": [["cb646"], ["cb999"]]}, "test-2: state [1]: unknown breaker 'cb999'"),
    ({**{f"test-{i}": [] for i in range(5)}, "test-0": [[0] * 9] * (MAX_PLAN_STATES + 1)},
     f"test-0: {MAX_PLAN_STATES + 1} states; a plan holds at most {MAX_PLAN_STATES}"),
    ({**{f"test-{i}": [] for i in range(5)}, "test-1": {"states": []}}, "test-1: expected a list of breaker states"),
    ([[0] * 9], "expected a mapping of scenario name"),
])
def test_a_plans_file_that_does_not_fit_the_frozen_set_is_one_error_line(tmp_path, shared_grid, plans, message):
    path = tmp_path / "plans.json"
    path.write_text(json.dumps(plans))
    with pytest.raises(ConfigError) as err:
        read_plans(str(path), shared_grid("ieee13").breaker_names, [f"test-{i}" for i in range(5)])
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("overrides, message", [
    (["policy=plans", "evaluate.frozen=f.json"], "policy: plans scores an external method's sequences"),
    (["policy=plans", "evaluate.plans=p.json"], "policy: plans scores an external method's sequences"),
    (["policy=greedy", "evaluate.plans=p.json"], "evaluate.plans: only policy=plans reads it (got policy=greedy)"),
    (["policy=plans", "evaluate.plans=p.json", "evaluate.frozen=f.json", "execution=turns"],
     "execution: the recipe runs a learned policy, not policy=plans"),
])
def test_plans_keys_are_checked_with_the_schema(overrides, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        compose(["task=evaluate", *overrides])


@pytest.mark.slow  # a task=evaluate command line: torch, MLflow's store and the grid before the refusal, ~20 s on 2 busy cores
def test_the_command_line_refuses_a_frozen_file_of_another_model_version_with_exit_2(frozen, tmp_path, marl_cli):
    path = edited(frozen, tmp_path, lambda d: d["optimum"].update(model_version=OPTIMUM_MODEL_VERSION - 1))
    plans = tmp_path / "plans.json"
    plans.write_text(json.dumps({f"test-{i}": [] for i in range(5)}))
    proc = marl_cli(tmp_path, "task=evaluate", "policy=plans", f"evaluate.frozen={path}", f"evaluate.plans={plans}")
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines()[-1] == (
        f"error: {path}: optimum.model_version {OPTIMUM_MODEL_VERSION - 1}, this code's is {OPTIMUM_MODEL_VERSION}: "
        "its optima come from another engine or MILP (freeze the set again)")
    assert not (tmp_path / "run" / "scenarios.csv").exists()


def test_a_frozen_optimum_forged_consistently_is_refused_not_scored_against(frozen, tmp_path, monkeypatch, shared_grid):
    """A file whose `optimal` state is feasible and worse, every figure made to agree (it passes the fresh-solve
    check), is refused against this run's own optimum; the scores are never taken against the file's claim."""
    monkeypatch.chdir(tmp_path)
    data, grid = frozen_data(frozen), shared_grid("ieee13")
    cfg = compose(["task=evaluate", *SET])
    draw_scenario(grid, sampler(cfg, "test", 11), 0)
    record = data["scenarios"][0]["optimum"]
    for dropped in record["closed_breakers"]:  # the optimum with one close undone, where that stays feasible
        closed = [b for b in record["closed_breakers"] if b != dropped]
        result = grid.evaluate_fresh(tuple(int(b in closed) for b in grid.breaker_names))
        if result.feasible and result.restored_weighted < record["optimum_weighted"]:
            break
    record.update(closed_breakers=closed, optimum_weighted=result.restored_weighted,
                  upper_bound_weighted=result.restored_weighted, optimum_rated_kw=result.restored_rated_kw,
                  optimum_kw=result.restored_kw)
    path = tmp_path / "forged.json"
    path.write_text(json.dumps(data))
    read_frozen(str(path), grid, cfg)  # the state holds up in OpenDSS: only a proof can tell
    with pytest.raises(ConfigError, match=rf"^{path}: scenario test-0: the file's optimal .* is not this code's proven optimum"):
        evaluate_task(compose(["task=evaluate", "policy=greedy", f"evaluate.frozen={path}"]))
