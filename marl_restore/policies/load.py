"""Learned policies read back from a training run: its directory, an MLflow run (``runs:/RUN_ID``) or
the run's logged model (``models:/MODEL_ID``, named ``dqn_policy``).

A run holds ``config.yaml`` (the resolved config it trained with) and ``policy/<group>.pt`` (each
agent's Q-network weights); so do the run's artifacts in MLflow and its logged model. Weights load
with ``torch.load(weights_only=True)``, so a tampered or foreign file is refused and never runs code.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from pathlib import Path

import torch
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ..config import Config, compose, merged
from ..errors import ConfigError


def fetch_run(source: str, tracking_uri: str) -> Path:
    """A local folder holding the run's config.yaml and policy/: the directory itself, or the MLflow run's
    (or logged model's) artifacts downloaded into a temporary folder."""
    if not source.startswith(("runs:/", "models:/")):
        folder = Path(source)
        if not (folder / "config.yaml").is_file() or not (folder / "policy").is_dir():
            raise ConfigError(f"policy: {folder} is not a training run directory (no config.yaml and policy/)")
        return folder
    from mlflow.artifacts import download_artifacts
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    target = Path(tempfile.mkdtemp(prefix="marl_restore_policy_"))
    try:
        if source.startswith("runs:/"):
            for part in ("config.yaml", "policy"):
                download_artifacts(artifact_uri=f"{source.rstrip('/')}/{part}", dst_path=str(target),
                                   tracking_uri=tracking_uri)
            return target
        # MLflow 3.18 resolves models:/ on the default store only: ask this store where the model lies
        model = MlflowClient(tracking_uri).get_logged_model(source.removeprefix("models:/").strip("/"))
        return Path(download_artifacts(artifact_uri=model.artifact_location, dst_path=str(target),
                                       tracking_uri=tracking_uri))
    except MlflowException as exc:
        raise ConfigError(f"policy: cannot read '{source}' from {tracking_uri} ({str(exc).splitlines()[0]})") from None


def run_config(folder: Path) -> Config:
    """The run's config; keys added to the schema since it ran take today's defaults."""
    try:
        data = OmegaConf.to_container(OmegaConf.load(folder / "config.yaml"), resolve=True)
    except (OSError, OmegaConfBaseException) as exc:
        raise ConfigError(f"policy: {folder / 'config.yaml'} is unreadable ({str(exc).splitlines()[0]})") from None
    return merged(Config, f"{folder / 'config.yaml'}: ", dataclasses.asdict(compose()), data)


def trained_run_id(folder: Path) -> str | None:
    """The MLflow run a training run directory logged to (its results.json), if it says."""
    try:
        run_id = json.loads((folder / "results.json").read_text()).get("mlflow_run_id")
    except (OSError, ValueError, AttributeError):
        return None
    return run_id if isinstance(run_id, str) and run_id.isalnum() else None


def load_weights(agents, folder: Path) -> None:
    for agent in agents:
        path = folder / "policy" / f"{agent.name}.pt"
        try:
            agent.qnet.load_state_dict(torch.load(path, weights_only=True))
        except FileNotFoundError:
            raise ConfigError(f"policy: {path} is missing (the run's agents differ from this case's)") from None
        except Exception as exc:  # unpickling refused, wrong shapes: never run it
            raise ConfigError(f"policy: {path} is not a policy of this case ({type(exc).__name__})") from None
