"""``policy=runs:/ID`` and ``models:/ID`` references (issue 35): ``runs:/ID/../../<folder>`` loaded weights
from any local folder; downloads left ``marl_restore_policy_*`` folders in the temp directory."""

import io
import tempfile

import pytest
import torch
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from marl_restore.config import compose
from marl_restore.errors import ConfigError
from marl_restore.tracking.runs import fetch_run, reference_id

RUN = "0123456789abcdef0123456789abcdef"


@pytest.mark.parametrize("source", [
    f"runs:/{RUN}/../../tmp", f"runs:/{RUN}/policy", "runs:/../x", "runs:/", f"runs:/{RUN.upper()}",
    "runs:/0123", f"runs://{RUN}", f"models:/m-{RUN}/..", "models:/dqn_policy/1", "models:/../../etc",
])
def test_references_with_path_parts_are_refused_naming_the_key(source):
    with pytest.raises(ConfigError) as info:
        reference_id(source, "policy")
    assert str(info.value).startswith(f"policy: '{source}' is not") and "\n" not in str(info.value)


def test_ids_and_folders_pass():
    assert reference_id(f"runs:/{RUN}") == ("runs", RUN) and reference_id(f"runs:/{RUN}/") == ("runs", RUN)
    assert reference_id(f"models:/m-{RUN}") == ("models", f"m-{RUN}") and reference_id("outputs/run") is None


def test_train_resume_refuses_the_same_references(tmp_path):
    from marl_restore.loops.checkpoint import locate

    with pytest.raises(ConfigError, match="train.resume: 'runs:/"):
        locate(f"runs:/{RUN}/../..", f"sqlite:///{tmp_path}/mlflow.db")


def test_a_downloaded_run_is_read_and_its_temporary_folder_removed(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    client = MlflowClient(uri)
    run = client.create_run(client.create_experiment("ieee13", artifact_location=str(tmp_path / "artifacts")))
    staged = tmp_path / "staged"
    (staged / "policy").mkdir(parents=True)
    OmegaConf.save(OmegaConf.structured(compose(["agent.hidden=[8]"])), staged / "config.yaml")
    buffer = io.BytesIO()
    torch.save({"w": torch.ones(2)}, buffer)
    (staged / "policy" / "mg1.pt").write_bytes(buffer.getvalue())
    client.log_artifact(run.info.run_id, str(staged / "config.yaml"))
    client.log_artifacts(run.info.run_id, str(staged / "policy"), "policy")
    fetched = fetch_run(f"runs:/{run.info.run_id}", uri)
    assert fetched.run_id == run.info.run_id and fetched.config.agent.hidden == [8]
    assert torch.load(io.BytesIO(fetched.weights["mg1"]), weights_only=True)["w"].sum() == 2
    assert not list((tmp_path / "tmp").iterdir())  # no marl_restore_policy_* left
    with pytest.raises(ConfigError, match="cannot read"):
        fetch_run(f"runs:/{RUN}", uri)  # no such run: an error, and still nothing left behind
    assert not list((tmp_path / "tmp").iterdir())


def test_a_bad_reference_is_refused_when_the_config_composes_before_any_work():
    with pytest.raises(ConfigError, match=r"^policy: 'runs:/.*/\.\./x' is not runs:/RUN_ID"):
        compose(["task=evaluate", f"policy=runs:/{RUN}/../x"])
    with pytest.raises(ConfigError, match=r"^train.resume: 'runs:/\.\./x' is not"):
        compose(["train.resume=runs:/../x"])
