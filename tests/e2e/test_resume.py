"""Resume: a run stopped at episode k and continued from its checkpoint ends exactly as an uninterrupted
run of the same seed; checkpoints are atomic, checksummed and load without running code. Real TorchRL,
real OpenDSS (IEEE13), real sqlite MLflow stores."""

import json
import os
import pickle
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

import marl_restore.tasks.train as train_module
from marl_restore.config import compose
from marl_restore.errors import ConfigError
from marl_restore.loops import checkpoint as ckpt
from marl_restore.tracking.store import store_lock

SHORT = ["+experiment=ieee13_masked", "train.episodes=10", "train.eval_every=3", "train.solution_repeats=1",
         "train.progress=false", "seed=4"]
TIMING = {"train_seconds", "solution_seconds", "resumed_from"}


def train_in(folder: Path, uri: str, *overrides: str, stop_at: int | None = None, base=None) -> dict:
    """train_task in-process with ``folder`` as the run directory, ``base`` (default SHORT) then ``overrides``;
    ``stop_at``: a real SIGTERM to this process while episode ``stop_at`` learns (the handler finishes the
    episode, checkpoints, stops)."""
    folder.mkdir(parents=True, exist_ok=True)
    learn, calls = train_module.learn_from, []

    def learn_and_signal(*args):
        calls.append(1)
        if len(calls) == stop_at:
            os.kill(os.getpid(), signal.SIGTERM)
        return learn(*args)

    saved = train_module.run_dir, train_module.learn_from, signal.getsignal(signal.SIGTERM), \
        signal.getsignal(signal.SIGINT)
    train_module.run_dir, train_module.learn_from = (lambda: folder), learn_and_signal
    try:
        return train_module.train_task(compose([*(SHORT if base is None else base), f"tracking.uri={uri}", *overrides]))
    finally:
        train_module.run_dir, train_module.learn_from = saved[:2]
        signal.signal(signal.SIGTERM, saved[2])
        signal.signal(signal.SIGINT, saved[3])


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    """An uninterrupted run, and one stopped by SIGTERM at episode 7 (checkpoints every 2 episodes) in another
    store."""
    tmp = tmp_path_factory.mktemp("resume")
    os.environ.setdefault("MARL_RESTORE_CACHE", str(tmp / "cache"))
    full = train_in(tmp / "full", f"sqlite:///{tmp}/full.db")
    with pytest.raises(KeyboardInterrupt):
        train_in(tmp / "stopped", f"sqlite:///{tmp}/mlflow.db", "train.checkpoint_every=2", stop_at=7)
    shutil.copytree(tmp / "stopped", tmp / "stopped_copy")  # as stopped, for the tests that damage copies of it
    return tmp, full


def test_a_stopped_run_resumed_ends_as_the_uninterrupted_one(stopped):
    tmp, full = stopped
    uri = f"sqlite:///{tmp}/mlflow.db"
    interrupted = json.loads((tmp / "stopped" / "results.json").read_text())
    assert interrupted["status"] == "interrupted" and interrupted["episodes"] == 7
    assert interrupted["checkpoint"].endswith("episode_0000007")  # written on the stop request, not at 6
    client = MlflowClient(tracking_uri=uri)
    run = client.get_run(interrupted["mlflow_run_id"])
    assert run.info.status == "KILLED" and run.data.tags["checkpoint_episode"] == "7"

    resumed = train_in(tmp / "resumed", uri, f"train.resume=runs:/{run.info.run_id}")
    assert resumed["resumed_from"]["episode"] == 7
    assert {k: v for k, v in resumed.items() if k not in TIMING | {"mlflow_run_id", "tracking_uri"}} == \
        {k: v for k, v in full.items() if k not in TIMING | {"mlflow_run_id", "tracking_uri"}}
    for group in ("mg1", "mg2"):
        a = torch.load(tmp / "full" / "policy" / f"{group}.pt", weights_only=True)
        b = torch.load(tmp / "resumed" / "policy" / f"{group}.pt", weights_only=True)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    a = ckpt.load_state(ckpt.find(tmp / "full")[0])["agents"]
    b = ckpt.load_state(ckpt.find(tmp / "resumed")[0])["agents"]
    for group in a:  # target networks and optimizer moments too
        for key, value in a[group]["agent"]["loss"].items():
            assert torch.equal(value, b[group]["agent"]["loss"][key]), key
        assert torch.equal(a[group]["agent"]["optimizer"]["state"][0]["exp_avg"],
                           b[group]["agent"]["optimizer"]["state"][0]["exp_avg"])

    run = client.get_run(interrupted["mlflow_run_id"])  # the same MLflow run, continued
    assert resumed["mlflow_run_id"] == run.info.run_id and run.info.status == "FINISHED"
    assert run.data.tags["resumed_from_episode"] == "7" and run.data.tags["status"] == "complete"
    assert [m.step for m in client.get_metric_history(run.info.run_id, "train/return")] == list(range(1, 11))
    assert len(client.search_runs([run.info.experiment_id])) == 1


def test_resume_into_a_store_that_does_not_know_the_run_tags_a_new_one(stopped, tmp_path):
    tmp, full = stopped
    folder = tmp_path / "stopped"
    shutil.copytree(tmp / "stopped_copy", folder)
    resumed = train_in(tmp_path / "resumed", f"sqlite:///{tmp_path}/other.db", f"train.resume={folder}")
    assert resumed["optimality_gap"] == full["optimality_gap"]
    run = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/other.db").get_run(resumed["mlflow_run_id"])
    parent = json.loads((folder / "results.json").read_text())["mlflow_run_id"]
    assert run.data.tags["resumed_from_run"] == parent and run.data.tags["resumed_from_episode"] == "7"
    assert run.info.status == "FINISHED"


def test_a_torn_or_corrupt_checkpoint_falls_back_to_the_previous_one_or_is_refused(stopped, tmp_path, caplog):
    tmp, _ = stopped
    folder = tmp_path / "run"
    shutil.copytree(tmp / "stopped_copy", folder)
    newest, previous = ckpt.checkpoints(folder / "checkpoints")
    assert (newest.name, previous.name) == ("episode_0000007", "episode_0000006")  # two kept
    with open(newest / "state.pt", "r+b") as handle:  # one flipped byte
        handle.seek(100)
        byte = handle.read(1)
        handle.seek(100)
        handle.write(bytes([byte[0] ^ 1]))
    path, manifest = ckpt.find(folder)
    assert path == previous and manifest["episode"] == 6
    assert f"{newest / 'state.pt'} does not match its checksum" in caplog.text
    assert "resuming from the previous checkpoint" in caplog.text
    (previous / "manifest.json").unlink()  # a torn write: no manifest
    with pytest.raises(ConfigError, match=r"train.resume: no usable checkpoint in .*no manifest.json \(a torn write\)"):
        ckpt.find(folder)


def test_a_crafted_pickle_is_refused_and_never_runs(stopped, tmp_path):
    tmp, _ = stopped
    folder = tmp_path / "run"
    shutil.copytree(tmp / "stopped_copy", folder)
    newest = ckpt.checkpoints(folder / "checkpoints")[0]
    marker = tmp_path / "ran"

    class Exploit:
        def __reduce__(self):
            return (Path.touch, (marker,))

    torch.save({"agents": Exploit()}, newest / "state.pt", pickle_module=pickle)
    manifest = json.loads((newest / "manifest.json").read_text())  # checksum updated: only the loader stands guard
    manifest["files"]["state.pt"] = ckpt._sha256(newest / "state.pt")
    (newest / "manifest.json").write_text(json.dumps(manifest))
    path, _ = ckpt.find(folder)
    with pytest.raises(ConfigError, match=r"state.pt is refused, it is not a checkpoint this code wrote"):
        ckpt.load_state(path)
    assert not marker.exists()


def test_a_resume_with_another_config_or_without_checkpoints_is_one_line(stopped, tmp_path):
    tmp, _ = stopped
    folder = tmp / "stopped_copy"
    with pytest.raises(ConfigError, match=r"train.resume: agent.lr=0.5 differs from the checkpoint's agent.lr=0.001"):
        ckpt.resume_config(compose([*SHORT, f"train.resume={folder}", "agent.lr=0.5"]))
    cfg, path, _ = ckpt.resume_config(compose([f"train.resume={folder}", "train.log_every=3"]))
    assert cfg.experiment_name == "ieee13_masked" and cfg.train.episodes == 10 and cfg.train.log_every == 3
    assert cfg.train.resume == str(path) and path.name == "episode_0000007"
    with pytest.raises(ConfigError, match=r"train.resume: no checkpoint in "):
        ckpt.resume_config(compose([f"train.resume={tmp_path}"]))
    with pytest.raises(ConfigError, match=r"train.resume: 'runs:/nope' is not runs:/RUN_ID"):
        compose(["train.resume=runs:/nope", f"tracking.uri=sqlite:///{tmp}/mlflow.db"])
    with pytest.raises(ConfigError, match=r"train.resume: no run '0{32}'"):
        ckpt.resume_config(compose([f"train.resume=runs:/{'0' * 32}", f"tracking.uri=sqlite:///{tmp}/mlflow.db"]))


def wait_for_episode(tmp_path: Path, proc, episode: int) -> str:
    """The run id once the store holds ``train/return`` at ``episode`` (the run logs every episode)."""
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if (tmp_path / "mlflow.db").exists():
            with store_lock(f"sqlite:///{tmp_path}/mlflow.db"):  # not while the run creates the tables
                client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
                client.search_experiments()
            experiment = client.get_experiment_by_name("ieee13")
            runs = client.search_runs([experiment.experiment_id]) if experiment else []
            steps = [m.step for r in runs for m in client.get_metric_history(r.info.run_id, "train/return")]
            if steps and max(steps) >= episode:
                return runs[0].info.run_id
        time.sleep(0.3)
    raise AssertionError(proc.stderr.read() if proc.poll() is not None else "the run did not get there in time")


@pytest.mark.slow  # a real process stopped and a second one resuming it
def test_sigterm_before_the_first_checkpoint_keeps_one_and_the_run_resumes_to_the_end(tmp_path, marl_cli):
    """A real training process, SIGTERMed mid-run before its first checkpoint interval: MLflow KILLED (never
    FINISHED), a checkpoint of the last episode done that loads; train.resume=runs:/RUN_ID finishes it."""
    proc = marl_cli(tmp_path, *SHORT, "train.episodes=20", "train.checkpoint_every=1000", "train.log_every=1",
                    background=True)
    run_id = wait_for_episode(tmp_path, proc, 3)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=120)
    assert proc.returncode != 0
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    assert client.get_run(run_id).info.status == "KILLED"
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert results["status"] == "interrupted" and 3 <= results["episodes"] < 20 and "optimality_gap" not in results
    path, manifest = ckpt.find(tmp_path / "run")
    assert manifest["episode"] == results["episodes"] and ckpt.load_state(path)["book"]["history"]

    proc = marl_cli(tmp_path, f"train.resume=runs:/{run_id}", run="resumed")
    assert proc.returncode == 0, proc.stderr[-3000:]
    resumed = json.loads((tmp_path / "resumed" / "results.json").read_text())
    assert resumed["status"] == "complete" and resumed["episodes"] == 20 and resumed["mlflow_run_id"] == run_id
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED" and run.data.tags["resumed_from_episode"] == str(results["episodes"])
    assert [m.step for m in client.get_metric_history(run_id, "train/return")] == list(range(1, 21))


def test_resuming_a_complete_run_is_refused(stopped):
    tmp, _ = stopped
    full_id = json.loads((tmp / "full" / "results.json").read_text())["mlflow_run_id"]
    with pytest.raises(ConfigError, match=rf"train.resume: MLflow run {full_id} in .* is complete; nothing to resume"):
        train_in(tmp / "again", f"sqlite:///{tmp}/full.db", f"train.resume=runs:/{full_id}")


def test_a_corrupt_checkpoint_is_refused_naming_its_checksum(stopped, tmp_path):
    """In-process (its command-line form, one line and exit 2: the slow test below)."""
    tmp, _ = stopped
    folder = tmp_path / "run"
    shutil.copytree(tmp / "stopped_copy", folder)
    for path in ckpt.checkpoints(folder / "checkpoints"):
        (path / "state.pt").write_bytes(b"garbage")
    with pytest.raises(ConfigError, match=r"^train.resume: no usable checkpoint in .*does not match its checksum"):
        train_in(tmp_path / "resumed", f"sqlite:///{tmp_path}/mlflow.db", f"train.resume={folder}")


@pytest.mark.slow  # a process start; the message itself: the test above
def test_a_corrupt_checkpoint_on_the_command_line_is_one_line_exit_2(stopped, tmp_path, marl_cli):
    tmp, _ = stopped
    folder = tmp_path / "run"
    shutil.copytree(tmp / "stopped_copy", folder)
    for path in ckpt.checkpoints(folder / "checkpoints"):
        (path / "state.pt").write_bytes(b"garbage")
    proc = marl_cli(tmp_path, f"train.resume={folder}", run="resumed")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    (line,) = [x for x in proc.stderr.splitlines() if x.startswith("error:")]
    assert line.startswith("error: train.resume: no usable checkpoint in") and "does not match its checksum" in line


@pytest.mark.slow
def test_sigkill_at_a_random_episode_then_resume_matches_the_uninterrupted_run_bit_for_bit(tmp_path, marl_cli):
    args = [*SHORT, "train.episodes=30", "train.checkpoint_every=1", "train.log_every=1"]
    proc = marl_cli(tmp_path, *args, run="full")
    assert proc.returncode == 0, proc.stderr[-3000:]
    full = json.loads((tmp_path / "full" / "results.json").read_text())
    (tmp_path / "mlflow.db").unlink()
    proc = marl_cli(tmp_path, *args, run="killed", background=True)
    run_id = wait_for_episode(tmp_path, proc, random.Random().randint(3, 25))
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db").get_run(run_id).info.status == "RUNNING"
    proc = marl_cli(tmp_path, f"train.resume={tmp_path}/killed", run="resumed")  # the pid is gone: resumable
    assert proc.returncode == 0, proc.stderr[-3000:]
    resumed = json.loads((tmp_path / "resumed" / "results.json").read_text())
    skip = TIMING | {"mlflow_run_id", "tracking_uri"}
    assert {k: v for k, v in resumed.items() if k not in skip} == {k: v for k, v in full.items() if k not in skip}
    for group in ("mg1", "mg2"):
        a = torch.load(tmp_path / "full" / "policy" / f"{group}.pt", weights_only=True)
        b = torch.load(tmp_path / "resumed" / "policy" / f"{group}.pt", weights_only=True)
        assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_sigkill_while_checkpointing_always_leaves_a_usable_checkpoint(tmp_path, marl_cli):
    for attempt in range(4):
        folder = f"run{attempt}"
        proc = marl_cli(tmp_path, *SHORT, "train.episodes=100000", "train.checkpoint_every=1", run=folder, background=True)
        deadline = time.time() + 240
        while not list((tmp_path / folder).glob("checkpoints/episode_*")) and time.time() < deadline:
            time.sleep(0.1)
        time.sleep(random.Random(attempt).uniform(0.5, 3.0))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        path, manifest = ckpt.find(tmp_path / folder)
        state = ckpt.load_state(path)
        assert len(state["book"]["history"]) == manifest["episode"]
        assert {a["buffer"]["_storage"]["_len"] for a in state["agents"].values()} == {manifest["episode"] * 10}


SCALED = ["+experiment=ieee13_scenarios", "env.communication=none", "agent.algorithm=iql", "train.refusals=true", "agent.network=mlp", "agent.batched=true", "train.episodes=12",
          "train.demonstrations=4", "train.eval_every=4", "train.validation_scenarios=2", "train.warmup_frames=10",
          "train.updates_per_episode=3", "train.solution_repeats=1", "train.progress=false", "seed=3"]


def same(x: torch.Tensor, y: torch.Tensor) -> bool:
    """Equal, but for float32 rounding: where the local observation carries OpenDSS outputs, the first solve
    after a resume starts from another previous solution (docs/running.md)."""
    return x.shape == y.shape and torch.allclose(x, y, rtol=1e-4, atol=1e-7)


def same_run(a: Path, b: Path, groups=("mg1", "mg2")) -> None:
    """Two run directories hold the same results.json (timings and MLflow ids aside), the same executed
    weights and the same final checkpoint (target networks, Adam moments, replay buffers)."""
    skip = TIMING | {"mlflow_run_id", "tracking_uri"}
    ra, rb = (json.loads((d / "results.json").read_text()) for d in (a, b))
    assert {k: v for k, v in ra.items() if k not in skip} == {k: v for k, v in rb.items() if k not in skip}
    for group in groups:
        pa, pb = (torch.load(d / "policy" / f"{group}.pt", weights_only=True) for d in (a, b))
        assert pa.keys() == pb.keys() and all(same(pa[k], pb[k]) for k in pa), group
    sa, sb = (ckpt.load_state(ckpt.find(d)[0])["agents"] for d in (a, b))
    for group in groups:
        for key, value in sa[group]["agent"]["loss"].items():
            assert same(value, sb[group]["agent"]["loss"][key]), (group, key)
        for k, state in sa[group]["agent"]["optimizer"]["state"].items():
            assert same(state["exp_avg_sq"], sb[group]["agent"]["optimizer"]["state"][k]["exp_avg_sq"])
        assert sa[group]["agent"]["target_updater"] == sb[group]["agent"]["target_updater"]


@pytest.mark.slow  # three runs with demonstrations and validation scenarios: ~80 s on the loaded 2 cores
def test_a_stopped_batched_run_with_demonstrations_resumes_as_the_uninterrupted_one(tmp_path):
    """agent.batched=true (the *_scenarios experiments) with teacher demonstrations: stopped at episode 5,
    resumed in the same MLflow run, it ends bit for bit as the run that was never stopped."""
    os.environ.setdefault("MARL_RESTORE_CACHE", str(tmp_path / "cache"))
    train_in(tmp_path / "full", f"sqlite:///{tmp_path}/full.db", base=SCALED)
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    with pytest.raises(KeyboardInterrupt):
        train_in(tmp_path / "stopped", uri, "train.checkpoint_every=0", stop_at=5, base=SCALED)
    resumed = train_in(tmp_path / "resumed", uri, f"train.resume={tmp_path}/stopped", base=SCALED)
    assert resumed["resumed_from"]["episode"] == 5
    same_run(tmp_path / "full", tmp_path / "resumed")
    run = MlflowClient(tracking_uri=uri).get_run(resumed["mlflow_run_id"])
    assert run.info.status == "FINISHED" and run.data.tags["resumed_from_episode"] == "5"


def kill_and_resume(tmp_path: Path, marl_cli, args: list[str], at: int) -> None:
    """An uninterrupted CLI run, one SIGKILLed once the store holds episode ``at``, its resume: the same
    results and weights, in the killed run's MLflow run, FINISHED."""
    proc = marl_cli(tmp_path, *args, run="full")
    assert proc.returncode == 0, proc.stderr[-3000:]
    (tmp_path / "mlflow.db").unlink()
    proc = marl_cli(tmp_path, *args, run="killed", background=True)
    run_id = wait_for_episode(tmp_path, proc, at)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    proc = marl_cli(tmp_path, f"train.resume={tmp_path}/killed", run="resumed")
    assert proc.returncode == 0, proc.stderr[-3000:]
    same_run(tmp_path / "full", tmp_path / "resumed")
    resumed = json.loads((tmp_path / "resumed" / "results.json").read_text())
    assert resumed["mlflow_run_id"] == run_id and resumed["resumed_from"]["episode"] >= 2
    assert MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db").get_run(run_id).info.status == "FINISHED"


@pytest.mark.slow
def test_sigkill_of_a_batched_run_with_demonstrations_then_resume_is_bit_for_bit(tmp_path, marl_cli):
    kill_and_resume(tmp_path, marl_cli, [*SCALED, "train.episodes=20", "train.checkpoint_every=1",
                                         "train.log_every=1"], random.Random().randint(3, 15))


@pytest.mark.slow
def test_sigkill_of_a_two_worker_run_then_resume_is_bit_for_bit(tmp_path, marl_cli):
    """Two worker processes (collector.overlap, the default: a batch in flight at each checkpoint): batches
    stack the workers' episodes in worker order and each worker's selector generator travels with its
    data, so collection is deterministic and resumes exactly."""
    kill_and_resume(tmp_path, marl_cli, [*SCALED, "train.episodes=16", "collector.workers=2", "train.checkpoint_every=1",
                                         "train.log_every=1"], random.Random().randint(3, 11))


def test_a_resume_on_another_case_or_with_a_changed_key_is_refused(stopped, tmp_path):
    """In-process (a refused resume on the command line: the corrupt-checkpoint tests)."""
    tmp, _ = stopped
    folder = tmp_path / "run"
    shutil.copytree(tmp / "stopped_copy", folder)
    for path in ckpt.checkpoints(folder / "checkpoints"):  # as if trained on other feeder files
        manifest = json.loads((path / "manifest.json").read_text())
        (path / "manifest.json").write_text(json.dumps({**manifest, "case": "0" * 64}))
    for args, message in (([f"train.resume={folder}"], "was trained on another case"),
                          ([f"train.resume={tmp / 'stopped_copy'}", "agent.batch_size=7"],
                           "agent.batch_size=7 differs from the checkpoint's agent.batch_size=64")):
        with pytest.raises(ConfigError) as refused:
            train_in(tmp_path / "resumed", f"sqlite:///{tmp_path}/mlflow.db", *args)
        assert str(refused.value).startswith("train.resume: ") and message in str(refused.value)


def test_checkpoints_downloaded_for_a_resume_leave_no_folder_behind(tmp_path):
    """train.resume=runs:/ID of a run whose folder is not on this machine downloads its uploaded
    checkpoints into a temporary folder, which is gone when the process ends."""
    code = f"""
import mlflow, pathlib
from mlflow.tracking import MlflowClient
from marl_restore.loops import checkpoint as ckpt
uri = "sqlite:///{tmp_path}/mlflow.db"
client = MlflowClient(tracking_uri=uri)
run = client.create_run(client.create_experiment("ieee13", artifact_location="{tmp_path}/artifacts"))
folder = pathlib.Path("{tmp_path}/upload/checkpoints/episode_0000001"); folder.mkdir(parents=True)
(folder / "manifest.json").write_text("{{}}")
client.log_artifacts(run.info.run_id, "{tmp_path}/upload/checkpoints", "checkpoints")
local = ckpt.locate("runs:/" + run.info.run_id, uri)
assert (local / "checkpoints" / "episode_0000001" / "manifest.json").is_file() or (local / "episode_0000001").is_dir()
print(local)
"""
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    proc = subprocess.run([sys.executable, "-c", code], env={**os.environ, "TMPDIR": str(scratch)},
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().startswith(str(scratch)) and not list(scratch.glob("marl_restore_resume_*"))
