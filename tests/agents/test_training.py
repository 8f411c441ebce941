"""Agents, training and tracking: real TorchRL modules, real OpenDSS, a real sqlite MLflow store."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mlflow.tracking import MlflowClient
from tensordict import TensorDict

from marl_restore.agents import JointEpsilonGreedy, epsilon, make_agents
from marl_restore.config import AgentConfig, group_defaults
from marl_restore.env import RestorationEnv
from marl_restore.policies import LearnedPolicy, execute


@pytest.fixture(scope="module", params=["power_flow", "budget"])
def env(request):
    return RestorationEnv("ieee13", horizon=10, mask_check=request.param)


@pytest.fixture(scope="module")
def feasible_states(env):
    import itertools

    return [s for s in itertools.product((0, 1), repeat=9) if env.grid.evaluate(s).feasible]


def test_epsilon_schedule_matches_the_paper():
    for episode in (0, 1, 10, 100, 1000):
        expected = 0.01 + (1.0 - 0.01) * math.exp(-0.02 * episode)
        assert epsilon(episode, 1.0, 0.01, 0.02) == pytest.approx(expected)
    assert epsilon(0, 1.0, 0.05, 0.1) == 1.0
    assert epsilon(10_000, 1.0, 0.05, 0.1) == pytest.approx(0.05)
    selector = JointEpsilonGreedy(["a"], lambda g, s: 0, None, schedule=(1.0, 0.01, 0.02))
    assert selector.eps == 1.0 and selector.step(100) == selector.eps == pytest.approx(epsilon(100, 1.0, 0.01, 0.02))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_repair_always_returns_a_valid_joint_action(env, feasible_states, data):
    state = data.draw(st.sampled_from(feasible_states))
    explore = data.draw(st.booleans())
    masks = env.action_masks(state)
    td = TensorDict({"breaker_state": torch.tensor(state, dtype=torch.int8)}, batch_size=())
    for g in env.group_names:
        q = data.draw(st.lists(st.floats(-10, 10), min_size=env.n_actions[g], max_size=env.n_actions[g]))
        td.set((g, "action_value"), torch.tensor(q))
        td.set((g, "action_mask"), masks[g])
    eps = 1.0 if explore else 0.0
    selector = JointEpsilonGreedy(env.group_names, env.actions.stay, env.is_joint_valid,
                                  seed=data.draw(st.integers(0, 2**31)), schedule=(eps, eps, 0.0))
    out = selector(td)
    actions = {g: int(out[g, "action"]) for g in env.group_names}
    assert env.is_joint_valid(actions, state)
    for g, a in actions.items():
        assert masks[g][a], (g, a)  # the stored action is valid under its stored mask
    if not explore and int(out["repair_rounds"]) == 0:
        for g in env.group_names:  # nothing to repair: plain masked argmax
            assert actions[g] == int(torch.where(masks[g], td[g, "action_value"], -torch.inf).argmax())


def test_unmasked_selection_does_not_repair(env):
    unmasked = RestorationEnv("ieee13", masked=False)
    td = unmasked.reset()
    for g in unmasked.group_names:
        td.set((g, "action_value"), torch.arange(unmasked.n_actions[g], dtype=torch.float32))
    selector = JointEpsilonGreedy(unmasked.group_names, unmasked.actions.stay, None, schedule=(0.0, 0.0, 0.0))
    out = selector(td)
    assert int(out["repair_rounds"]) == 0
    assert all(int(out[g, "action"]) == unmasked.n_actions[g] - 1 for g in unmasked.group_names)


@pytest.fixture
def short_run(masked_run):
    """The session's 30-episode ieee13_masked run (seed 3): its folder, holding run/, mlflow.db, stdout, stderr."""
    return masked_run.parent


def test_console_is_plain_and_the_job_log_holds_the_run(short_run):
    """Not a terminal: no colour codes, no progress bar, no MLflow table-creation notes; the summary names
    the run directory and the MLflow run id, and Hydra's job log has it too."""
    results = json.loads((short_run / "run" / "results.json").read_text())
    out, err = (short_run / "stdout").read_text(), (short_run / "stderr").read_text()
    assert "\x1b[" not in out + err and "\r" not in out + err
    assert "torchrl" not in out + err and "Creating initial MLflow database tables" not in out + err
    (summary,) = [line for line in out.splitlines() if line.startswith("ieee13_masked: restored")]
    assert f"run {short_run / 'run'}, MLflow run {results['mlflow_run_id']} in sqlite:///" in summary
    assert summary in (short_run / "run" / "__main__.log").read_text()


def test_training_run_is_tracked_in_mlflow(short_run):
    results = json.loads((short_run / "run" / "results.json").read_text())
    for key in ("task", "feeder", "available_kw", "optimum_weighted", "optimum_kw", "optimum_pct_of_generation",
                "experiment", "seed", "agents", "masked", "single_agent", "restored_kw", "restored_weighted",
                "restored_pct_of_generation", "optimality_gap", "violations_train", "violations_eval", "episodes",
                "train_seconds", "solution_seconds", "sequence", "mlflow_run_id"):
        assert key in results, key
    assert results["status"] == "complete" and results["episodes"] == 30
    assert results["experiment"] == "ieee13_masked" and results["agents"] == 2 and results["masked"] is True
    assert results["violations_train"] == 0  # masks + repair
    assert results["optimality_gap"] == pytest.approx(1 - results["restored_weighted"] / results["optimum_weighted"])

    client = MlflowClient(tracking_uri=f"sqlite:///{short_run}/mlflow.db")
    run = client.get_run(results["mlflow_run_id"])
    assert run.info.status == "FINISHED" and run.info.run_name == "ieee13_masked"
    assert client.get_experiment(run.info.experiment_id).name == "ieee13"
    assert run.data.params["agent.lr"] == "0.001" and run.data.params["env.masked"] == "True"
    assert run.data.params["train.episodes"] == "30"
    assert not {k for k in run.data.params if k.split(".")[0] in ("benchmark", "map", "report", "scenarios", "plan",
                                                                   "policy")}  # other tasks' config
    assert set(k for k in run.data.params if k.startswith("scenario.")) == {"scenario.kind"}  # fixed: no distribution
    assert {"feeder": "ieee13", "agents": "2", "masked": "True", "single_agent": "False", "seed": "3",
            "experiment": "ieee13_masked", "coupling": "networked", "observation": "paper", "scenario": "fixed",
            "der_rating": "per_phase", "weights": "spec", "status": "complete", "mlflow.source.name": "marl_restore",
            "mlflow.source.type": "LOCAL"}.items() <= run.data.tags.items()
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    assert run.data.tags.get("mlflow.source.git.commit", "") == commit and run.data.tags["pid"].isdigit()
    assert [m.step for m in client.get_metric_history(run.info.run_id, "train/return")] == list(range(1, 31))
    namespaces = {k.split("/")[0] for k in run.data.metrics}
    assert namespaces == {"train", "check", "final", "time"}
    for metric in ("train/restored_kw", "train/violations", "train/epsilon", "train/loss/mg1", "train/loss/mg2",
                   "train/frames_per_s", "check/policy_weighted", "check/policy_gap", "final/optimality_gap",
                   "final/solution_seconds", "time/update_s", "time/collect_s", "time/power_flows"):
        assert metric in run.data.metrics, metric
    assert not {"agents", "masked", "seed", "available_kw", "final/agents", "final/seed"} & set(run.data.metrics)
    times = [m.value for m in client.get_metric_history(run.info.run_id, "time/update_s")]
    assert times == sorted(times) and times[-1] > 0  # cumulative seconds
    assert sum(run.data.metrics[f"time/{k}_s"] for k in ("collect", "update", "check", "logging", "checkpoint")) \
        <= results["train_seconds"]
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"config.yaml", "results.json", "training_curve.png", "sequence.csv", "sequence.png", "policy"} == artifacts
    assert {"policy/mg1.pt", "policy/mg2.pt"} == {a.path for a in client.list_artifacts(run.info.run_id, "policy")}
    (model,) = client.search_logged_models([run.info.experiment_id])
    assert (model.name, model.source_run_id, str(model.status)) == ("dqn_policy", run.info.run_id, "READY")
    assert [o.model_id for o in run.outputs.model_outputs] == [model.model_id]  # the run table's Models column
    assert {"config.yaml", "policy"} == {a.path for a in client.list_logged_model_artifacts(model.model_id)}


def test_runs_table_shows_the_evaluated_restored_load(short_run):
    """The runs table shows each metric's value at its highest step: the restored load it shows is the
    decentralized evaluation's, not the last exploring episode's."""
    results = json.loads((short_run / "run" / "results.json").read_text())
    client = MlflowClient(tracking_uri=f"sqlite:///{short_run}/mlflow.db")
    (run,) = client.search_runs([client.get_experiment_by_name("ieee13").experiment_id])  # the table's query
    restored = {k: v for k, v in run.data.metrics.items() if k.endswith(("restored_kw", "restored_weighted"))}
    assert restored["final/restored_kw"] == pytest.approx(results["restored_kw"])
    assert restored["final/restored_weighted"] == pytest.approx(results["restored_weighted"])
    assert set(restored) == {"final/restored_kw", "final/restored_weighted", "train/restored_kw",
                             "train/restored_weighted"}  # per-episode values only under train/
    last = results["episodes"]
    assert [(m.step, m.value) for m in client.get_metric_history(run.info.run_id, "final/restored_kw")] == [
        (last, pytest.approx(results["restored_kw"]))]


def test_checkpoint_restores_the_training_state(short_run):
    from marl_restore.loops import checkpoint as ckpt

    path, manifest = ckpt.find(short_run / "run")
    assert path.name == "episode_0000030" and manifest["episode"] == 30
    state = ckpt.load_state(path)  # weights_only=True
    env = RestorationEnv("ieee13")
    agents = make_agents(env, group_defaults(AgentConfig, "agent/dqn.yaml"))
    for agent in agents:
        agent.load_state_dict(state["agents"][agent.name]["agent"])
        assert agent.optimizer.state_dict()["state"]  # Adam moments came back too
        agent.buffer.load_state_dict(state["agents"][agent.name]["buffer"])
        assert len(agent.buffer) == 30 * env.horizon  # every transition of the run, restorable
    assert {"torch", "numpy", "python"} <= set(state["rng"]) and len(state["book"]["history"]) == 30


def test_policy_reloads_to_the_same_greedy_actions(short_run):
    results = json.loads((short_run / "run" / "results.json").read_text())
    env = RestorationEnv("ieee13")
    torch.manual_seed(123)
    reloaded, fresh = make_agents(env, group_defaults(AgentConfig, "agent/dqn.yaml")), make_agents(env, group_defaults(AgentConfig, "agent/dqn.yaml"))
    for agent in reloaded:
        agent.load_policy(short_run / "run" / "policy" / f"{agent.name}.pt")
    replay = execute(env, LearnedPolicy(reloaded))
    assert [r["actions"] for r in replay["sequence"]] == [r["actions"] for r in results["sequence"]]
    assert replay["restored_weighted"] == results["restored_weighted"]
    differs = False
    for bits in range(2 ** 9):
        obs = torch.tensor([(bits >> i) & 1 for i in range(9)], dtype=torch.float32)
        for group in env.group_names:
            local = obs[env.group_breakers[group]]
            differs |= LearnedPolicy(reloaded)(group, local, set()) != LearnedPolicy(fresh)(group, local, set())
    assert differs  # the check can fail: an untrained network acts differently


def test_bad_training_config_is_one_line(tmp_path, marl_cli):
    proc = marl_cli(tmp_path, "train.episodes=0")
    assert proc.returncode == 2 and "train.episodes" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow  # three processes racing to create one store
def test_parallel_jobs_can_create_one_fresh_store(tmp_path):
    code = ("import sys; from marl_restore.config import compose; from marl_restore.tracking import Tracker\n"
            f"cfg = compose(['tracking.uri=sqlite:///{tmp_path}/mlflow.db'])\n"
            "with Tracker(cfg, 'ieee13', 'job' + sys.argv[1], {}, directory='.') as t:\n    t.log({'x': 1.0}, 1)\n")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(i)], stderr=subprocess.PIPE, text=True)
             for i in range(3)]
    errors = [p.communicate(timeout=120)[1] for p in procs]
    assert all(p.returncode == 0 for p in procs), errors
    runs = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db").search_runs(
        [MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db").get_experiment_by_name("ieee13").experiment_id])
    assert sorted(r.info.run_name for r in runs) == ["job0", "job1", "job2"]


@pytest.mark.slow  # a real CLI training run that fails: about a minute
def test_failed_run_ends_failed_and_says_so(tmp_path, marl_cli):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "checkpoints").write_text("not a folder")  # the first checkpoint cannot be written
    proc = marl_cli(tmp_path, "+experiment=ieee13_masked", "train.episodes=50", "train.checkpoint_every=5")
    assert proc.returncode != 0
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert results["status"] == "failed" and results["episodes"] == 5 and "error" in results
    assert "optimality_gap" not in results
    run = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db").get_run(results["mlflow_run_id"])
    assert run.info.status == "FAILED" and run.data.tags["status"] == "failed"


@pytest.mark.slow  # task=benchmark times every lever, spawned workers too
def test_benchmark_compares_the_fast_and_the_naive_configuration(tmp_path, marl_cli):
    proc = marl_cli(tmp_path, "task=benchmark", "benchmark.env_steps=20", "benchmark.train_episodes=2",
                   "benchmark.repeats=1", "benchmark.lever_repeats=1", "benchmark.optimum_scenarios=2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert results["task"] == "benchmark" and results["status"] == "complete" and results["feeder"] == "ieee13"
    fast, naive = results["configurations"]["fast"], results["configurations"]["naive"]
    assert (fast["cache_size"], fast["budget_screen"]) == (65536, True)
    assert (naive["cache_size"], naive["budget_screen"], naive["mask_check"]) == (0, False, "power_flow")
    for row in (fast, naive):
        assert row["env_cold"]["steps"] == row["env_warm"]["steps"] == 20
        assert row["env_cold"]["steps_per_s"] > 0 and row["env_warm"]["steps_per_s"] > 0
        assert row["train"]["episodes"] == 2 and row["train"]["frames_per_s"] > 0 and row["solution_seconds"] > 0
    assert fast["env_warm"]["solves"] == 0 and naive["env_warm"]["solves"] == naive["env_cold"]["solves"]
    assert fast["env_cold"]["solves"] < naive["env_cold"]["solves"]
    assert results["speedup"]["env_cold_steps_per_s"] > 1
    opt = results["optimum"]
    assert opt["milp_optimum_weighted"] == opt["enumeration_optimum_weighted"] == pytest.approx(16368.0)
    assert results["speedup"]["optimum_seconds"] > 0
    assert "env steps/s, cold cache" in proc.stdout
    upd, workers = results["levers"]["batched_update"], results["levers"]["workers"]
    assert upd["agents"] == 2 and upd["per_agent_seconds_per_episode"]["median"] > 0
    assert results["batched_update_speedup"] > 0 and results["workers_speedup"] > 0
    assert workers["workers_1"]["frames"] > 0 and workers["workers_2"]["env_steps_per_s"]["median"] > 0
    reuse = results["levers"]["milp_reuse"]
    assert reuse["scenarios"] == 2 and reuse["optimal"] == {"fresh": 2, "reused": 2}
    assert results["milp_reuse_speedup"] > 0 and results["optimum_seconds_median"] > 0


def test_refusals_teach_what_the_mask_ruled_out():
    env = RestorationEnv("ieee13", seed=0)
    agents = make_agents(env, group_defaults(AgentConfig, "agent/dqn.yaml"))
    batch = env.rollout(10, break_when_any_done=False)
    steps = batch.select(*agents[0].keys).reshape(-1)
    refused = agents[0].refusals(steps, penalty=-1.0)
    name = agents[0].name
    mask = steps[name, "action_mask"]
    assert refused is not None and 0 < refused.numel() <= steps.numel()
    rows = (~mask).any(-1).nonzero().flatten()
    original = mask[rows].gather(-1, refused[name, "action"].unsqueeze(-1)).squeeze(-1)
    assert not original.any()  # every stored action is one the mask ruled out ...
    assert refused[name, "action_mask"].gather(-1, refused[name, "action"].unsqueeze(-1)).all()  # ... now admitted
    assert torch.equal(refused["next", name, "observation"], steps[rows][name, "observation"])  # rolled back
    assert (refused["next", "reward"] == -1.0).all()
    agents[0].extend(batch, refusal_penalty=-1.0)
    assert len(agents[0].buffer) == steps.numel() + refused.numel()
    assert math.isfinite(agents[0].update())


