"""A training run read back for execution: its directory, an MLflow run (``runs:/RUN_ID``) or the run's
logged model (``models:/MODEL_ID``, named ``dqn_policy``).

A run holds ``config.yaml`` (the resolved config it trained with) and ``policy/<group>.pt`` (each
agent's Q-network weights); so do the run's artifacts in MLflow and its logged model. References are
held to an id (no path parts: ``runs:/ID/../..`` would reach any folder); downloads go to a temporary
folder that is removed before :func:`fetch_run` returns, the config parsed and the weight files read.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

from ..config import Config, compose, merged
from ..config_rules import REFERENCES, reference_problem
from ..errors import ConfigError
from ..safe_load import UnreadableFile, load_mapping

RUN_ID = REFERENCES["runs:/"][0]  # MLflow's run ids: uuid4 hex
MAX_WEIGHT_FILE = 1 << 30  # bytes of one agent's weights (agent.hidden bounds a real one far below)


@dataclasses.dataclass
class TrainedRun:
    config: Config  # what it trained with
    weights: dict[str, bytes]  # group name -> the bytes of policy/<group>.pt (read with torch.load weights_only)
    run_id: str | None  # its MLflow run, when known
    where: str  # the reference as given, for messages


def reference_id(source: str, key: str = "policy") -> tuple[str, str] | None:
    """(``runs`` or ``models``, the id) of an MLflow reference, None for a folder; a ConfigError naming
    ``key`` when the id is not one (path parts, other characters)."""
    problem = reference_problem(source)
    if problem:
        raise ConfigError(f"{key}: {problem}")
    for prefix in REFERENCES:
        if source.startswith(prefix):
            return prefix.removesuffix(":/"), source.removeprefix(prefix).removesuffix("/")
    return None


def fetch_run(source: str, tracking_uri: str) -> TrainedRun:
    """The run behind ``source`` (a directory, ``runs:/RUN_ID`` or ``models:/MODEL_ID``)."""
    ref = reference_id(source)
    if ref is None:
        return _read_run(Path(source), source, None)
    with tempfile.TemporaryDirectory(prefix="marl_restore_policy_") as target:
        folder = _download(ref, source, tracking_uri, Path(target))
        return _read_run(folder, source, ref[1] if ref[0] == "runs" else None)


def _download(ref: tuple[str, str], source: str, tracking_uri: str, target: Path) -> Path:
    from mlflow.artifacts import download_artifacts
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    scheme, ident = ref
    try:
        if scheme == "runs":
            for part in ("config.yaml", "policy"):
                download_artifacts(artifact_uri=f"runs:/{ident}/{part}", dst_path=str(target), tracking_uri=tracking_uri)
            return target
        # MLflow 3.18 resolves models:/ on the default store only: ask this store where the model lies
        model = MlflowClient(tracking_uri).get_logged_model(ident)
        return Path(download_artifacts(artifact_uri=model.artifact_location, dst_path=str(target),
                                       tracking_uri=tracking_uri))
    except MlflowException as exc:
        raise ConfigError(f"policy: cannot read '{source}' from {tracking_uri} ({str(exc).splitlines()[0]})") from None


def _read_run(folder: Path, source: str, run_id: str | None) -> TrainedRun:
    if not (folder / "config.yaml").is_file() or not (folder / "policy").is_dir():
        raise ConfigError(f"policy: {source} is not a training run directory (no config.yaml and policy/)")
    weights = {}
    for file in sorted((folder / "policy").glob("*.pt")):
        if file.stat().st_size > MAX_WEIGHT_FILE:
            raise ConfigError(f"policy: {source}: policy/{file.name} is larger than {MAX_WEIGHT_FILE >> 20} MB")
        weights[file.stem] = file.read_bytes()
    label = folder / "config.yaml" if run_id is None and not source.startswith("models:/") else f"{source}/config.yaml"
    return TrainedRun(run_config(folder, str(label)), weights, run_id or trained_run_id(folder), source)


def run_config(folder: Path, label: str | None = None) -> Config:
    """The run's config; keys added to the schema since it ran take today's defaults. Messages name
    ``label`` (the file as the user knows it) or the file."""
    path, label = folder / "config.yaml", label or str(folder / "config.yaml")
    try:
        data = load_mapping(path)
    except (OSError, UnreadableFile) as exc:
        raise ConfigError(f"policy: {label} is unreadable ({str(exc).removeprefix(str(path) + ': ')})") from None
    return merged(Config, f"{label}: ", dataclasses.asdict(compose()), data)


def trained_run_id(folder: Path) -> str | None:
    """The MLflow run a training run directory logged to (its results.json), if it says."""
    try:
        run_id = load_mapping(folder / "results.json").get("mlflow_run_id")
    except (OSError, UnreadableFile):
        return None
    return run_id if isinstance(run_id, str) and RUN_ID.fullmatch(run_id) else None
