"""task=evaluate and the policies on held-out scenarios: real OpenDSS, real TorchRL, real sqlite MLflow."""

import json
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from marl_restore.config import compose
from marl_restore.env import RestorationEnv
from marl_restore.errors import ConfigError
from marl_restore.grid.scenario import ScenarioSampler, draw_scenario
from marl_restore.tasks.evaluate import evaluate_task
from marl_restore.policies import GreedyLocal, execute

RANDOM = ScenarioSampler(der_available=(0.5, 1.0), load_scale=(0.8, 1.2), priority_probability=0.2,
                         priority_weight=(2.0, 5.0), stuck_open=0.1, faulted=0.05, seed=3)


def cli(tmp_path, *args):
    return subprocess.run([sys.executable, "-m", "marl_restore", f"hydra.run.dir={tmp_path / 'run'}",
                           f"tracking.uri=sqlite:///{tmp_path}/mlflow.db", "train.progress=false", *args],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)


# conftest's scenarios_run: ieee13_scenarios, 12 episodes, a check every 3 on 3 validation scenarios
SCENARIOS_RUN = ("+experiment=ieee13_scenarios", "env.communication=none", "agent.algorithm=iql", "train.refusals=true", "train.episodes=12", "train.solution_repeats=1",
                 "train.demonstrations=5", "train.eval_every=3", "train.validation_scenarios=3")


@pytest.fixture
def trained(scenarios_run):
    return scenarios_run


@pytest.mark.parametrize("policy", ["greedy", "greedy_multi", "milp", "greedy_local", "greedy_local_clock", "greedy_island_clock", "trained"])
def test_evaluate_runs_every_policy_on_five_held_out_scenarios(policy, trained, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    source = str(trained) if policy == "trained" else policy
    out = evaluate_task(compose(["scenario=random", f"policy={source}", "scenarios.count=5", "scenarios.seed=11"]))
    assert out["scenarios"] == len(out["per_scenario"]) == 5 and out["violations"] == 0
    assert out["policy_kind"] == ("learned" if policy == "trained" else policy)
    assert 0 <= out["mean_gap"] <= out["worst_gap"] <= 1 and 0 <= out["within_1pct"] <= 1
    for row in out["per_scenario"]:
        assert row["restored_weighted"] <= row["optimum_weighted"] + 1e-6  # nothing beats the optimum
        assert row["optimum_status"] == "optimal" and row["scenario"].startswith("test-")
    if policy == "milp":
        assert out["worst_gap"] == pytest.approx(0.0, abs=1e-9) and out["rejected"] == 0
    if policy in ("greedy", "greedy_multi"):
        assert out["rejected"] == 0  # every move is checked before it is taken
    lines = (tmp_path / "scenarios.csv").read_text().splitlines()
    assert len(lines) == 6 and lines[0].startswith("scenario,")
    assert (tmp_path / "gap_distribution.png").stat().st_size > 5000


def test_the_execution_recipe_completes_a_learned_policy_and_is_refused_for_a_baseline(trained, tmp_path, monkeypatch):
    """The run's own recipe with no flags; the local greedy completion never restores less than the plain
    joint steps (it only adds closes that pass the check); execution=turns 0 violations; refused for a baseline."""
    monkeypatch.chdir(tmp_path)
    overrides = ["task=evaluate", "scenario=random", f"policy={trained}", "scenarios.count=5", "scenarios.seed=11"]
    plain = evaluate_task(compose(overrides))
    assert plain["execution"] == {"turns": False, "fill": "none", "phase_screen": False}  # the run trained joint
    filled = evaluate_task(compose(overrides + ["execution=joint", "execution.fill=greedy_local_priority"]))
    assert filled["execution"]["fill"] == "greedy_local_priority" and filled["violations"] == 0
    for a, b in zip(plain["per_scenario"], filled["per_scenario"]):
        assert a["scenario"] == b["scenario"] and b["restored_weighted"] >= a["restored_weighted"] - 1e-6
    taking_turns = evaluate_task(compose(overrides + ["execution=turns"]))
    assert taking_turns["execution"] == {"turns": True, "fill": "greedy_local_priority", "phase_screen": True}
    assert taking_turns["violations"] == 0 and taking_turns["scenarios"] == 5
    for baseline in ("greedy", "greedy_local"):
        with pytest.raises(ConfigError, match=f"execution: the recipe runs a learned policy, not policy={baseline}"):
            evaluate_task(compose(["task=evaluate", "scenario=random", f"policy={baseline}", "execution=turns"]))


def test_fill_takes_turns_and_bans_what_was_refused():
    env = RestorationEnv("ieee123", observation="local", mask_check="budget", horizon=5)
    stay = lambda g, obs, banned: env.actions.idle(g, bool(obs[0] == 1))  # noqa: E731
    result = execute(env, stay, fill=GreedyLocal(env))
    steps = result["sequence"]
    assert steps and result["violations"] == 0 and result["restored_weighted"] > 0
    asked, closed = [], set()
    for s in steps:  # every step of the completion: exactly one agent asks, the others stay
        moving = [(g, a) for g, a in s["actions"].items() if a.startswith("close") and a.split()[1] not in closed]
        assert len(moving) == 1
        asked.append((moving[0], s["executed"]))
        if s["executed"]:
            closed.add(moving[0][1].split()[1])
    assert closed == set(result["closed_breakers"])
    refused = [m for m, ok in asked if not ok]
    assert len(refused) == len(set(refused))  # a refused close is never asked again
    assert result["rejected"] == len(refused) and len(steps) <= env.horizon * len(env.group_names)


def test_turns_run_the_policy_as_the_fill_runs_its_completion():
    """turns=True: no joint step, the policy asked one agent per step from the post-outage state."""
    env = RestorationEnv("ieee123", observation="local", mask_check="budget", horizon=5)
    stay = lambda g, obs, banned: env.actions.idle(g, bool(obs[0] == 1))  # noqa: E731
    completion = execute(env, stay, fill=GreedyLocal(env))
    taking_turns = execute(env, GreedyLocal(env), turns=True)
    assert [s["actions"] for s in taking_turns["sequence"]] == [s["actions"] for s in completion["sequence"]]
    assert taking_turns["state"] == completion["state"] and taking_turns["rejected"] == completion["rejected"]


def test_every_policy_sees_the_same_scenarios(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    names = {}
    for policy in ("greedy", "milp"):
        out = evaluate_task(compose(["scenario=random", f"policy={policy}", "scenarios.count=3"]))
        names[policy] = [(r["scenario"], r["optimum_weighted"]) for r in out["per_scenario"]]
    assert names["greedy"] == names["milp"]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**16), steps=st.lists(st.integers(0, 2**31), min_size=10, max_size=10))
def test_masked_play_never_reaches_an_infeasible_state_in_random_scenarios(seed, steps):
    env = RestorationEnv("ieee13", scenario=ScenarioSampler(**{**RANDOM.__dict__, "seed": seed}), seed=seed)
    td = env.reset()
    for k in steps:
        env.set_seed(k)
        td = env.step(env.rand_action(td))
        nxt = td["next"]
        assert env.grid.is_feasible(nxt["breaker_state"])  # a jointly invalid action is rolled back ...
        for group in env.group_names:  # ... and every single action the mask admits is feasible in this scenario
            mask = nxt[group, "action_mask"]
            for a in mask.nonzero().flatten().tolist():
                state = env.joint_next_state({**{g: env.actions.stay(g, nxt["breaker_state"]) for g in env.group_names},
                                              group: a}, nxt["breaker_state"])
                assert env.grid.is_feasible(state)
        td = td["next"] if not nxt["done"].item() else env.reset()


def test_greedy_local_needs_the_local_observation():
    with pytest.raises(ValueError, match="observation=local"):
        GreedyLocal(RestorationEnv("ieee13"))
    env = RestorationEnv("ieee13", observation="local")
    result = execute(env, GreedyLocal(env))
    assert result["violations"] == 0 and result["restored_weighted"] > 0


@pytest.mark.slow  # four CLI runs: about a minute
def test_bad_policy_and_scenario_keys_are_one_error_line(tmp_path):
    for args, message in ((["task=evaluate", f"policy={tmp_path / 'nope'}"], "is not a training run directory"),
                          (["task=evaluate"], "policy: give a run directory"),
                          (["task=evaluate", "scenario=bogus"], "scenario: no config 'bogus'"),
                          (["task=evaluate", "+scenario.bogus=1", "policy=greedy"], "scenario.bogus")):
        proc = cli(tmp_path, *args)
        assert proc.returncode == 2, (args, proc.stderr[-2000:])
        last = proc.stderr.strip().splitlines()[-1]
        assert last.startswith("error: ") and message in last, (args, last)


def test_a_policy_of_another_feeder_is_refused(trained):
    with pytest.raises(ConfigError, match="trained on ieee13, not ieee123"):
        evaluate_task(compose(["feeder=ieee123", f"policy={trained}"]))


def test_a_policy_sees_each_scenario_it_is_run_on(tmp_path):
    """The same env runs scenario after scenario: its observations must follow the grid's active one."""
    env = RestorationEnv("ieee13", observation="local")
    grid = env.grid
    draws = [draw_scenario(grid, RANDOM, i) for i in range(3)]
    results = []
    for scenario in draws:
        grid.set_scenario(scenario)
        results.append(execute(env, GreedyLocal(env))["restored_weighted"])
    fresh = []
    for scenario in draws:
        other = RestorationEnv("ieee13", observation="local")
        other.grid.set_scenario(scenario)
        fresh.append(execute(other, GreedyLocal(other))["restored_weighted"])
    assert results == fresh


def test_an_evaluation_into_another_store_is_tagged_not_nested(trained, tmp_path, monkeypatch):
    """In-process into a store without the training run (the command line: the nested test below)."""
    monkeypatch.chdir(tmp_path)
    out = evaluate_task(compose(["task=evaluate", "scenario=random", f"policy={trained}", "scenarios.count=2",
                                 f"tracking.uri=sqlite:///{tmp_path}/mlflow.db"]))
    assert out["policy_kind"] == "learned" and out["scenarios"] == 2 and (tmp_path / "scenarios.csv").is_file()
    _, run = evaluation_run(f"sqlite:///{tmp_path}/mlflow.db", out)  # a store without the training run: tag, no nesting
    assert run.data.tags["trained_run_id"] == out["trained_run_id"] and "mlflow.parentRunId" not in run.data.tags


def evaluation_run(store: str, results: dict):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=store)
    return client, client.get_run(results["mlflow_run_id"])


def test_an_evaluation_is_an_mlflow_run_nested_under_its_training_run(trained, tmp_path):
    from marl_restore.tracking.report import finished_runs

    store = f"sqlite:///{trained.parent / 'mlflow.db'}"  # the store the training run logged to
    proc = subprocess.run([sys.executable, "-m", "marl_restore", f"hydra.run.dir={tmp_path / 'run'}", f"tracking.uri={store}",
                           "task=evaluate", "scenario=random", f"policy={trained}", "scenarios.count=2"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads((tmp_path / "run" / "results.json").read_text())
    training = json.loads((trained / "results.json").read_text())["mlflow_run_id"]
    client, run = evaluation_run(store, out)
    assert run.info.status == "FINISHED" and run.info.experiment_id == client.get_run(training).info.experiment_id
    assert run.data.tags["task"] == "evaluate" and run.data.tags["trained_run_id"] == training
    assert run.data.tags["mlflow.parentRunId"] == training  # the UI nests it under the training run
    assert run.data.metrics["evaluate/mean_gap"] == pytest.approx(out["mean_gap"])
    assert run.data.metrics["evaluate/scenarios"] == 2 and run.data.params["policy"] == f"runs:/{training}"
    assert run.info.run_name == "ieee13_scenarios s0" and 0 < run.info.end_time - run.info.start_time < 600_000
    trained_params = client.get_run(training).data.params  # the env and recipe the policy ran with, not the command's
    assert {k: v for k, v in run.data.params.items() if k.startswith(("env.", "execution."))} == {
        k: v for k, v in trained_params.items() if k.startswith(("env.", "execution."))}
    started = int((trained / ".hydra" / "config.yaml").stat().st_mtime * 1000)  # the training job's start, set-up included
    assert client.get_run(training).info.start_time == started
    model = client.get_run(training).outputs.model_outputs[0].model_id  # the model's page lists the evaluation
    assert {m.key for m in client.get_logged_model(model).metrics if m.run_id == run.info.run_id} >= {"mean_gap_pct"}
    assert {"scenarios.csv", "gap_distribution.png"} <= {f.path for f in client.list_artifacts(run.info.run_id)}
    from marl_restore.config import ExecutionConfig
    from marl_restore.policies.recipe import label
    from marl_restore.tracking.evaluation import evaluation_runs
    from marl_restore.tracking.standings import standings

    recipe = label(ExecutionConfig(**out["execution"]))
    assert run.data.tags["execution"] == recipe
    sets = standings(client, evaluation_runs(client, ["ieee13"]), tmp_path)  # the report's standings
    (entry,) = [e for e in sets if any(r.get("run_id") == run.info.run_id for r in e["rows"])]
    seed = client.get_run(training).data.tags["seed"]
    name = f"learned {client.get_run(training).info.run_name} seed {seed}, execution={recipe}"
    assert entry["rows"][0]["policy"] == "optimum" and [r["policy"] for r in entry["rows"] if r["learned"]] == [name]
    records, _ = finished_runs(client, ["ieee13"])  # task=report reads training runs only
    assert training in {r.run_id for r in records} and out["mlflow_run_id"] not in {r.run_id for r in records}


def test_an_evaluation_into_an_unusable_store_is_one_error_line_before_any_work(tmp_path):
    (tmp_path / "not_a_db").write_text("plain text")
    proc = subprocess.run([sys.executable, "-m", "marl_restore", f"hydra.run.dir={tmp_path / 'run'}",
                           f"tracking.uri=sqlite:///{tmp_path / 'not_a_db'}", "task=evaluate", "scenario=random",
                           "policy=greedy", "scenarios.count=2"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and last.startswith("error: tracking.uri: ") and "not_a_db" in last, last
    assert not (tmp_path / "run" / "scenarios.csv").exists()


def checks(store: str, run_id: str) -> dict[int, tuple[float, float]]:
    """Episode -> (validation share, refused actions) of a scenario run's periodic checks."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=store)
    share = {m.step: m.value for m in client.get_metric_history(run_id, "check/policy_share")}
    refused = {m.step: m.value for m in client.get_metric_history(run_id, "check/policy_rejected")}
    return {e: (share[e], refused[e]) for e in share}


def test_keep_best_executes_the_best_check(trained):
    """The executed policy is the best check under train.best_by (ties: the later one)."""
    first = json.loads((trained / "results.json").read_text())  # ieee13_scenarios.yaml: most_restored
    seen = checks(f"sqlite:///{trained.parent / 'mlflow.db'}", first["mlflow_run_id"])
    assert len(seen) == 4 and first["final_policy_value"] == pytest.approx(seen[12][0])  # eval_every=3
    assert first["selected_episode"] == max(seen, key=lambda e: (seen[e][0], -seen[e][1], e))


@pytest.mark.slow  # one more training
def test_keep_best_ranks_the_checks_by_train_best_by(trained, tmp_path):
    """The same training ranked the other way: the same checks, the selection follows train.best_by."""
    first = json.loads((trained / "results.json").read_text())
    seen = checks(f"sqlite:///{trained.parent / 'mlflow.db'}", first["mlflow_run_id"])
    proc = cli(tmp_path, *SCENARIOS_RUN, "train.best_by=fewest_refused")
    assert proc.returncode == 0, proc.stderr[-3000:]
    other = json.loads((tmp_path / "run" / "results.json").read_text())
    assert seen == checks(f"sqlite:///{tmp_path}/mlflow.db", other["mlflow_run_id"])
    assert other["selected_episode"] == max(seen, key=lambda e: (-seen[e][1], seen[e][0], e))


@pytest.mark.slow  # a second training, by the command line
def test_training_checks_run_the_recipe_task_evaluate_runs_by_default(trained, tmp_path, monkeypatch):
    """execution=turns changes what the checks measure, not the training; the run records the recipe, and
    task=evaluate of the run, with no flags, executes it so: on the checks' own validation scenarios it
    restores what the check of the selected episode measured."""
    from mlflow.tracking import MlflowClient

    from marl_restore.env import sampler
    from marl_restore.grid import RestorationGrid

    histories, runs = {}, {}
    for mode in ("joint", "turns"):  # joint: the session's scenarios_run (execution unset trains joint)
        folder = trained if mode == "joint" else tmp_path / mode / "run"
        if mode == "turns":
            (tmp_path / mode).mkdir()
            proc = cli(tmp_path / mode, *SCENARIOS_RUN, "execution=turns")
            assert proc.returncode == 0, proc.stderr[-3000:]
        runs[mode] = json.loads((folder / "results.json").read_text())
        client = MlflowClient(tracking_uri=f"sqlite:///{folder.parent}/mlflow.db")
        histories[mode] = {key: {m.step: m.value for m in client.get_metric_history(runs[mode]["mlflow_run_id"], key)}
                           for key in ("train/return", "check/policy_share")}
    assert histories["joint"]["train/return"] == histories["turns"]["train/return"]
    assert histories["joint"]["check/policy_share"] != histories["turns"]["check/policy_share"]
    monkeypatch.chdir(tmp_path)
    overrides = ["+experiment=ieee13_scenarios", "env.communication=none", "agent.algorithm=iql", "train.refusals=true", "task=evaluate", f"policy={tmp_path / 'turns' / 'run'}",
                 "scenarios.split=val", "scenarios.count=3"]
    cfg = compose(overrides)
    out = evaluate_task(cfg)
    assert out["execution"] == {"turns": True, "fill": "greedy_local_priority", "phase_screen": True}
    grid, draws = RestorationGrid("ieee13"), sampler(cfg, "val", 0)
    shares = []
    for i, row in enumerate(out["per_scenario"]):
        draw_scenario(grid, draws, i)
        shares.append(row["restored_weighted"] / grid.total_weighted)
    selected = runs["turns"]["selected_episode"]
    assert sum(shares) / 3 == pytest.approx(histories["turns"]["check/policy_share"][selected], abs=1e-9)
    one_key = evaluate_task(compose([*overrides, "execution.phase_screen=false"]))  # the run's recipe but one key
    assert one_key["execution"] == {"turns": True, "fill": "greedy_local_priority", "phase_screen": False}
    with pytest.raises(ConfigError, match="execution.fill: greedy_local_priority .* env.observation=local"):
        compose(["+experiment=ieee13_masked", "execution=turns"])
