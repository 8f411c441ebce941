"""MLflow tracking: one experiment per feeder, one run per training job, metrics logged in batches.

Store: ``tracking.uri`` in config, else ``$MLFLOW_TRACKING_URI``, else sqlite ``mlflow.db`` in the
working directory (artifacts beside it in ``mlruns/``). :func:`check_store` tries it before any work,
each request waiting at most ``tracking.timeout`` seconds. One sqlite call costs tens of ms, so
per-episode metrics are buffered and sent with ``MlflowClient.log_batch`` at each flush.

A store that fails mid-run never stops the training: whatever it did not take stays buffered and is
retried at later flushes (back-off doubling from 1 s up to ``tracking.retry_seconds``); at the end
of the run delivery is retried for up to ``tracking.retry_seconds`` (not at all after a stop request),
then everything the run logged goes to a local fallback store, ``<run dir>/fallback/mlflow.db``, and
:attr:`Tracker.fallback` says so.

A run is tagged with its host, pid and the pid's start time, so that a RUNNING run whose process is
gone (SIGKILL: MLflow cannot end it) can be told from a live one (:mod:`.provenance`). Its MLflow
start time is the job's, its end time when it ended, whenever the store takes them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import logging
import math
import os
import sqlite3
import threading
import time
from pathlib import Path

from mlflow.entities import DatasetInput, LoggedModelInput, LoggedModelOutput, Metric, Param, RunTag
from mlflow.tracking import MlflowClient

from ..config import Config, other_tasks_keys
from ..errors import ConfigError
from ..logs import quiet_mlflow
from .provenance import job_started_ms, process_alive, process_tags, source_tags

log = logging.getLogger(__name__)
quiet_mlflow()

MAX_BATCH = 1000  # MLflow's limit of metrics per log_batch call
UNUSED_IN_TRAINING = other_tasks_keys("train")
# The logged model: not named like a run artifact folder (MLflow lists a run's "policy/" with a model "policy")
MODEL_NAME, MODEL_TYPE = "dqn_policy", "marl_restore.dqn_policy"


def tracking_uri(cfg: Config | None = None) -> str:
    uri = (cfg.tracking.uri if cfg is not None else None) or os.environ.get("MLFLOW_TRACKING_URI")
    return uri or f"sqlite:///{Path.cwd() / 'mlflow.db'}"


def uri_key(cfg: Config) -> str:
    """Where the store's URI came from, for error messages."""
    return "MLFLOW_TRACKING_URI" if not cfg.tracking.uri and os.environ.get("MLFLOW_TRACKING_URI") else "tracking.uri"


def training_params(cfg: Config) -> dict[str, str]:
    """The config a training run uses, flattened: no other task's keys, no scenario distribution
    when the scenario is fixed."""
    data = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in UNUSED_IN_TRAINING}
    if cfg.scenario.kind == "fixed":
        data["scenario"] = {"kind": "fixed"}
        data["train"].pop("validation_scenarios")
    return flat_params(data)


def flat_params(data: dict) -> dict[str, str]:
    """Nested config data as MLflow params: dotted keys, values as text within MLflow's length limit."""
    out = {}

    def walk(prefix, node):
        if isinstance(node, dict):
            for k, v in node.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        else:
            out[prefix] = str(node)[:6000]

    walk("", data)
    return out


@contextlib.contextmanager
def store_calls(timeout: float):
    """HTTP requests to the store wait at most ``timeout`` s and are not retried by MLflow (the
    tracker retries on its own schedule); no download progress bars, no run links printed to stdout."""
    values = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0", "MLFLOW_HTTP_REQUEST_TIMEOUT": str(max(1, math.ceil(timeout))),
              "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR": "false", "MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT": "true"}
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def reason(exc: BaseException) -> str:
    """The innermost cause of a store error, on one line."""
    while (exc.__cause__ or exc.__context__) is not None:
        exc = exc.__cause__ or exc.__context__
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:200]}" if text else type(exc).__name__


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


def check_store(cfg: Config) -> None:
    """The store answers and takes writes, or a ConfigError naming it: a sqlite file that opens as a
    database in a folder that can be made (its tables are created here, on first use), any other store
    answering within ``tracking.timeout`` s."""
    uri, timeout, key = tracking_uri(cfg), cfg.tracking.timeout, uri_key(cfg)
    if uri.startswith("sqlite:///"):
        db = Path(uri.removeprefix("sqlite:///"))
        try:
            db.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{key}: cannot create the folder of the MLflow store {uri} ({reason(exc)})") from None
        try:
            with contextlib.closing(sqlite3.connect(db, timeout=timeout)) as connection:
                connection.execute("PRAGMA schema_version")  # a file that is no database fails here
        except sqlite3.Error as exc:
            raise ConfigError(f"{key}: {db} is not a usable sqlite database ({reason(exc)})") from None
    try:
        with store_calls(timeout), store_lock(uri):
            MlflowClient(tracking_uri=uri).search_experiments(max_results=1)
    except Exception as exc:
        raise ConfigError(f"{key}: the MLflow store {uri} does not answer ({reason(exc)}; "
                          f"waited at most {timeout:g} s)") from None


_PENDING, _SETTLED = object(), object()  # a delivery's outcome before it ends, and once the loop has counted it


@dataclasses.dataclass
class Cursor:
    """How much of a run's log one store holds."""

    tags: set = dataclasses.field(default_factory=set)
    metrics: int = 0
    artifacts: int = 0
    model_id: str | None = None
    model_done: bool = False
    inputs_done: bool = False
    ended: bool = False


class Tracker:
    """A run in the MLflow store. Use as a context manager: failed runs end FAILED, interrupts KILLED.

    Everything logged is kept (``tags``, ``metrics``, ``artifacts``, the policy ``model``) with a
    :class:`Cursor` of what the store took; a failed delivery is retried later, never raised."""

    def __init__(self, cfg: Config, experiment: str, run_name: str, tags: dict[str, str], directory: Path,
                 resume: dict | None = None, params: dict[str, str] | None = None, start_ms: int | None = None):
        """``resume``: a checkpoint's manifest; its MLflow run continues (back to RUNNING, tagged
        ``resumed_from_episode``) when this store holds it, else a new run is tagged with it.
        ``params``: the run's params (default: the training config, :func:`training_params`).
        ``start_ms``: the run's start time (default: the job's, :func:`job_started_ms`)."""
        self.uri, self.timeout, self.retry_seconds = tracking_uri(cfg), cfg.tracking.timeout, cfg.tracking.retry_seconds
        self.experiment, self.run_name, self.directory = experiment, run_name, Path(directory)
        self.params = [Param(k, v) for k, v in (training_params(cfg) if params is None else params).items()]
        self.tags = {**source_tags(), **process_tags(), **{k: str(v) for k, v in tags.items()}}
        self.metrics: list[Metric] = []
        self.artifacts: list[tuple[Path, str | None]] = []
        self.model: list[tuple[Path, str | None]] = []
        self.inputs: tuple[list[DatasetInput], list[LoggedModelInput]] = ([], [])
        self.start_ms = job_started_ms(directory) if start_ms is None else int(start_ms)
        self.status, self.end_ms = None, None
        self.failures, self.retry_at, self.fallback = 0, 0.0, None
        self._worker: threading.Thread | None = None
        self._outcome, self._outcome_counted = _SETTLED, False
        self.resumed = False
        if resume is not None:
            self.tags["resumed_from_episode"] = str(resume["episode"])
        try:
            with store_calls(self.timeout):
                if resume is not None and resume.get("mlflow_run_id"):
                    self.client, self.experiment_id, self.run_id = self._continue_run(self.uri, resume)
                else:
                    self.client, self.experiment_id, self.run_id = self._create_run(self.uri, self.tags)
        except ConfigError:
            raise
        except Exception as exc:
            raise ConfigError(f"{uri_key(cfg)}: cannot create a run in the MLflow store {self.uri} "
                              f"({reason(exc)})") from None
        self.cursor = Cursor(tags=set() if self.resumed else set(self.tags))  # a continued run gets its tags at the first flush

    def _create_run(self, uri: str, tags: dict[str, str]) -> tuple[MlflowClient, str, str]:
        with store_lock(uri):  # a new client of a fresh sqlite store creates its tables
            client = MlflowClient(tracking_uri=uri)
            exp = client.get_experiment_by_name(self.experiment)
            if exp is None:
                artifacts = None
                if uri.startswith("sqlite:///"):
                    artifacts = (Path(uri.removeprefix("sqlite:///")).parent / "mlruns").resolve().as_uri()
                experiment_id = client.create_experiment(self.experiment, artifact_location=artifacts)
            else:
                experiment_id = exp.experiment_id
        run_id = client.create_run(experiment_id, start_time=self.start_ms, run_name=self.run_name, tags=tags).info.run_id
        for i in range(0, len(self.params), 100):
            client.log_batch(run_id, params=self.params[i:i + 100])
        return client, experiment_id, run_id

    def _continue_run(self, uri: str, resume: dict) -> tuple[MlflowClient, str, str]:
        """The checkpoint's run, set back to RUNNING (its params stay as logged), or a new run tagged with
        the original when this store does not know it."""
        from mlflow.exceptions import MlflowException

        parent = resume["mlflow_run_id"]
        with store_lock(uri):
            client = MlflowClient(tracking_uri=uri)
        try:
            run = client.get_run(parent)
        except MlflowException:
            run = None
        if run is None or run.info.lifecycle_stage != "active":
            self.tags.update(resumed_from_run=parent, resumed_from_store=str(resume.get("tracking_uri")))
            return self._create_run(uri, self.tags)
        if run.info.status == "RUNNING" and process_alive(run.data.tags):
            raise ConfigError(f"train.resume: MLflow run {parent} is still running (pid {run.data.tags.get('pid')} on "
                              f"{run.data.tags.get('host')}); stop it first")
        if run.info.status == "FINISHED" and run.data.tags.get("status") == "complete":
            raise ConfigError(f"train.resume: MLflow run {parent} in {uri} is complete; nothing to resume")
        client.update_run(parent, status="RUNNING")
        log.info("tracking: continuing MLflow run %s in %s from episode %s", parent, uri, resume["episode"])
        self.resumed = True
        return client, run.info.experiment_id, parent

    def log(self, metrics: dict[str, float], step: int, model_id: str | None = None,
            dataset: DatasetInput | None = None) -> None:
        """Buffered: nothing reaches the store until flush(). ``model_id``: the values are also the logged
        model's metrics (its page lists them), measured on ``dataset`` when given."""
        now = int(time.time() * 1000)
        on = {"dataset_name": dataset.dataset.name, "dataset_digest": dataset.dataset.digest} if dataset else {}
        for key, value in metrics.items():
            if value is not None and math.isfinite(float(value)):
                self.metrics.append(Metric(key, float(value), now, int(step), model_id=model_id,
                                           **(on if model_id else {})))

    def log_inputs(self, datasets: list[DatasetInput], models: list[LoggedModelInput] = ()) -> None:
        """The run's inputs: the data sets it was measured on (the runs table's Dataset column), the logged
        models it used."""
        self.inputs = (list(datasets), list(models))

    def set_tags(self, tags: dict[str, str]) -> None:
        self.tags.update({k: str(v) for k, v in tags.items()})
        self.cursor.tags -= set(tags)

    def artifact(self, path: Path | str, subdir: str | None = None) -> None:
        """A file or a folder (uploaded at the next flush)."""
        if Path(path).exists():
            self.artifacts.append((Path(path), subdir))

    def log_model(self, files: list[tuple[Path, str | None]]) -> None:
        """An MLflow logged model (the run's Models column) holding ``files`` (path, folder inside the model)."""
        self.model = files

    def _deliver(self, client: MlflowClient, experiment_id: str, run_id: str, cursor: Cursor,
                 own_models: bool = True) -> None:
        """Whatever ``cursor`` says the store lacks; raises on the first failure, the cursor kept.
        ``own_models=False`` (another store): no links to logged models of this one."""
        tags = [RunTag(k, v) for k, v in dict(self.tags).items() if k not in cursor.tags]
        if tags:
            client.log_batch(run_id, tags=tags)
            cursor.tags |= {t.key for t in tags if self.tags.get(t.key) == t.value}  # not one set again meanwhile
        datasets, models = self.inputs
        if (datasets or models) and not cursor.inputs_done:
            client.log_inputs(run_id, datasets=datasets, models=models if own_models else None)
            cursor.inputs_done = True
        metrics = self.metrics if own_models else [Metric(m.key, m.value, m.timestamp, m.step) for m in self.metrics]
        while cursor.metrics < len(metrics):
            batch = metrics[cursor.metrics:cursor.metrics + MAX_BATCH]
            client.log_batch(run_id, metrics=batch)
            cursor.metrics += len(batch)
        while cursor.artifacts < len(self.artifacts):
            path, subdir = self.artifacts[cursor.artifacts]
            (client.log_artifacts if path.is_dir() else client.log_artifact)(run_id, str(path), subdir)
            cursor.artifacts += 1
        if self.model and not cursor.model_done:
            if cursor.model_id is None:
                cursor.model_id = client.create_logged_model(experiment_id, name=MODEL_NAME, source_run_id=run_id,
                                                             model_type=MODEL_TYPE).model_id
            for path, subdir in self.model:
                upload = client.log_model_artifacts if path.is_dir() else client.log_model_artifact
                upload(cursor.model_id, str(path), subdir)
            client.finalize_logged_model(cursor.model_id, "READY")
            step = max((m.step for m in self.metrics), default=0)
            client.log_outputs(run_id, [LoggedModelOutput(cursor.model_id, step)])
            cursor.model_done = True
        if self.status is not None and not cursor.ended:
            client.set_terminated(run_id, status=self.status, end_time=self.end_ms)
            cursor.ended = True

    def flush(self, force: bool = False) -> bool:
        """Send what the store lacks (unless backing off after a failure); True when it holds everything.
        The delivery runs in a worker thread the loop waits on for at most ``tracking.timeout`` s; while a
        delivery still hangs on the store (a locked sqlite file waits ~20 s per call) no other starts, so a
        stalled store costs the loop that wait once per retry window."""
        if self._worker is not None:
            if self._worker.is_alive():
                return False
            self._settle()
        if not force and time.monotonic() < self.retry_at:
            return False
        self._outcome = _PENDING
        self._worker = threading.Thread(target=self._deliver_now, name="mlflow-delivery", daemon=True)
        self._worker.start()
        self._worker.join(self.timeout)
        if self._worker.is_alive():
            self._failed(TimeoutError(f"no answer within tracking.timeout={self.timeout:g} s"))
            self._outcome_counted = True
            return False
        return self._settle()

    def _deliver_now(self) -> None:
        try:
            with store_calls(self.timeout):
                self._deliver(self.client, self.experiment_id, self.run_id, self.cursor)
            self._outcome = None
        except Exception as exc:  # the worker's failure, settled by the loop's thread
            self._outcome = exc

    def _settle(self) -> bool:
        """The finished delivery's outcome, counted once; True when it delivered everything."""
        outcome, counted = self._outcome, self._outcome_counted
        self._outcome, self._outcome_counted = _SETTLED, False
        if outcome is _SETTLED or outcome is _PENDING:
            return False
        if outcome is not None:
            if not counted:
                self._failed(outcome)
            return False
        if self.failures:
            log.info("tracking: the MLflow store %s answers again; everything buffered is delivered", self.uri)
            self.failures = 0
        return True

    def _failed(self, exc: BaseException) -> None:
        self.failures += 1
        self.retry_at = time.monotonic() + min(2.0 ** (self.failures - 1), self.retry_seconds)
        if self.failures == 1:
            log.warning("tracking: the MLflow store %s failed (%s); training goes on, %d metric values "
                        "buffered, retrying", self.uri, reason(exc), len(self.metrics) - self.cursor.metrics)

    def end(self, status: str, wait: float | None = None) -> None:
        """The run's status, after everything else; a store that keeps failing for ``wait`` seconds
        (default ``retry_seconds``) leaves the whole run in the local fallback store."""
        self.status, self.end_ms = status, int(time.time() * 1000)
        deadline = time.monotonic() + (self.retry_seconds if wait is None else wait)
        try:
            while not self.flush(force=True):
                if time.monotonic() >= deadline:
                    self.fallback = self._write_fallback()
                    return
                time.sleep(max(0.05, min(self.retry_at, deadline) - time.monotonic()))
        except KeyboardInterrupt:  # a second stop request: no more waiting
            self.fallback = self._write_fallback()

    def _write_fallback(self) -> dict | None:
        folder = self.directory / "fallback"
        uri = f"sqlite:///{(folder / 'mlflow.db').resolve()}"
        tags = {**self.tags, "fallback_of": f"{self.uri} run {self.run_id}"}
        try:
            client, experiment_id, run_id = self._create_run(uri, tags)
            self._deliver(client, experiment_id, run_id, Cursor(tags=set(tags)), own_models=False)
        except Exception as exc:
            log.error("tracking: the MLflow store %s failed and so did the local fallback store %s (%s); the run's "
                      "files stay in %s", self.uri, uri, reason(exc), self.directory)
            return None
        log.warning("tracking: the MLflow store %s did not take the run %s; everything it logged (%d metric "
                    "values, %d artifacts) is in the local store %s, run %s", self.uri, self.run_id,
                    len(self.metrics), len(self.artifacts), uri, run_id)
        return {"uri": uri, "run_id": run_id, "unreachable": self.uri, "original_run_id": self.run_id}

    def __enter__(self) -> "Tracker":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.end("FINISHED")
        elif issubclass(exc_type, KeyboardInterrupt):
            self.end("KILLED", wait=0)  # a stop request does not wait for the store
        else:
            self.end("FAILED")
        return False
