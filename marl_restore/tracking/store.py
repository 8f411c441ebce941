"""MLflow tracking: one experiment per feeder, one run per training job, metrics logged in batches.

Store: ``tracking.uri`` in config, else ``$MLFLOW_TRACKING_URI``, else sqlite ``mlflow.db`` in the
working directory (artifacts beside it in ``mlruns/``). One sqlite call costs tens of ms, so
per-episode metrics are buffered and sent with ``MlflowClient.log_batch``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import math
import os
import time
from pathlib import Path

from mlflow.entities import Metric, Param, RunTag
from mlflow.tracking import MlflowClient

from ..config import Config

MAX_BATCH = 1000  # MLflow's limit of metrics per log_batch call


def tracking_uri(cfg: Config | None = None) -> str:
    uri = (cfg.tracking.uri if cfg is not None else None) or os.environ.get("MLFLOW_TRACKING_URI")
    return uri or f"sqlite:///{Path.cwd() / 'mlflow.db'}"


def flatten(cfg: Config) -> dict[str, str]:
    out = {}

    def walk(prefix, node):
        if isinstance(node, dict):
            for k, v in node.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        else:
            out[prefix] = str(node)[:6000]

    walk("", dataclasses.asdict(cfg))
    return out


@contextlib.contextmanager
def store_lock(uri: str):
    """Serialise first use of a sqlite store: parallel jobs creating its tables at once collide."""
    if not uri.startswith("sqlite:///"):
        yield
        return
    db = Path(uri.removeprefix("sqlite:///"))
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(f"{db}.lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


class Tracker:
    """A run in the MLflow store. Use as a context manager: failed runs end FAILED, interrupts KILLED."""

    def __init__(self, cfg: Config, experiment: str, run_name: str, tags: dict[str, str]):
        self.uri = tracking_uri(cfg)
        with store_lock(self.uri):
            self.client = MlflowClient(tracking_uri=self.uri)
            exp = self.client.get_experiment_by_name(experiment)
            if exp is None:
                artifacts = None
                if self.uri.startswith("sqlite:///"):
                    artifacts = (Path(self.uri.removeprefix("sqlite:///")).parent / "mlruns").resolve().as_uri()
                experiment_id = self.client.create_experiment(experiment, artifact_location=artifacts)
            else:
                experiment_id = exp.experiment_id
        self.run = self.client.create_run(experiment_id, run_name=run_name,
                                          tags={k: str(v) for k, v in tags.items()})
        self.run_id = self.run.info.run_id
        self._pending: list[Metric] = []
        params = [Param(k, v) for k, v in flatten(cfg).items()]
        for i in range(0, len(params), 100):
            self.client.log_batch(self.run_id, params=params[i:i + 100])

    def log(self, metrics: dict[str, float], step: int) -> None:
        """Buffered: nothing reaches the store until flush()."""
        now = int(time.time() * 1000)
        for key, value in metrics.items():
            if value is not None and math.isfinite(float(value)):
                self._pending.append(Metric(key, float(value), now, int(step)))

    def flush(self) -> None:
        while self._pending:
            batch, self._pending = self._pending[:MAX_BATCH], self._pending[MAX_BATCH:]
            self.client.log_batch(self.run_id, metrics=batch)

    def log_final(self, results: dict) -> None:
        numeric = {k: float(v) for k, v in results.items()
                   if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))}
        numeric.update({k: float(v) for k, v in results.items() if isinstance(v, bool)})
        self.log(numeric, step=0)
        self.flush()

    def set_tags(self, tags: dict[str, str]) -> None:
        self.client.log_batch(self.run_id, tags=[RunTag(k, str(v)) for k, v in tags.items()])

    def artifact(self, path: Path | str, subdir: str | None = None) -> None:
        path = Path(path)
        if path.is_dir():
            self.client.log_artifacts(self.run_id, str(path), subdir)
        elif path.is_file():
            self.client.log_artifact(self.run_id, str(path), subdir)

    def end(self, status: str) -> None:
        try:
            self.flush()
        finally:
            self.client.set_terminated(self.run_id, status=status)

    def __enter__(self) -> "Tracker":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.end("FINISHED")
        elif issubclass(exc_type, KeyboardInterrupt):
            self.end("KILLED")
        else:
            self.end("FAILED")
        return False
