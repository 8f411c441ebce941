"""Hydra multiruns that survive a failing job: the job is recorded and the sweep goes on.

In a multirun each job's failure (bad input or an error during the run; a training run's MLflow run
then ends FAILED) is caught in the job, printed as one ``error:`` line and written to
``<job dir>/job_failed.json``; Hydra sees the job return and launches the rest. When the sweep ends,
:class:`SweepSummary` (a Hydra callback, conf/config.yaml) writes ``<sweep dir>/sweep_summary.json``
listing every job with its overrides, status, results.json and MLflow run, and the process exits
non-zero naming the failed jobs (2 when every failure was bad input, else 1).

A multirun runs on the config it was launched with: when it starts, :class:`SweepSummary` copies the
config folders (the package's ``conf/`` and any ``--config-dir``) to ``<sweep dir>/conf_snapshot/`` and
points Hydra's loader there, so every job, launched now or later, composes from that copy; editing
``conf/`` while a sweep runs neither changes nor fails its remaining jobs.
"""

from __future__ import annotations

import json
import logging
import shutil
import traceback
from importlib import resources
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from .safe_load import UnreadableFile, load_mapping

log = logging.getLogger(__name__)

SNAPSHOT = "conf_snapshot"
FAILED = "job_failed.json"
SUMMARY = "sweep_summary.json"
ended: list[dict] = []  # the summaries of the sweeps this process ran (read by __main__ for its exit code)


def record_failure(exc: BaseException, bad_input: bool) -> str:
    """The job's failure as ``<job dir>/job_failed.json``; the one line to print."""
    hc = HydraConfig.get()
    folder = Path(hc.runtime.output_dir)
    overrides = list(hc.overrides.task)
    message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    data = {"job": hc.job.num, "overrides": overrides, "status": "bad input" if bad_input else "failed",
            "error": message if bad_input else f"{type(exc).__name__}: {message}"}
    if not bad_input:
        data["traceback"] = traceback.format_exception(exc)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / FAILED).write_text(json.dumps(data, indent=1) + "\n")
    return f"sweep job #{hc.job.num} ({' '.join(overrides)}) {data['status']}: {data['error']}"


def _job(folder: Path) -> dict | None:
    try:
        hydra_cfg = OmegaConf.load(folder / ".hydra" / "hydra.yaml").hydra
        overrides = list(OmegaConf.load(folder / ".hydra" / "overrides.yaml"))
    except OSError:
        return None
    job: dict[str, Any] = {"job": hydra_cfg.job.num, "overrides": overrides, "directory": str(folder)}
    if (folder / FAILED).exists():
        failure = _readable(folder / FAILED)
        job.update(status=failure.get("status", "unknown"), error=failure.get("error"))
    elif (folder / "results.json").exists():
        results = _readable(folder / "results.json")
        job.update(status=results.get("status", "unreadable results.json"), results=str(folder / "results.json"))
    else:
        job["status"] = "unknown (no results.json: the job did not end here)"
    if (folder / "results.json").exists():
        job["mlflow_run_id"] = _readable(folder / "results.json").get("mlflow_run_id")
    return job


def _folder(path: str) -> Path:
    """The folder of a Hydra search path entry (``pkg://module`` or ``file://dir``)."""
    if path.startswith("pkg://"):
        return Path(str(resources.files(path.removeprefix("pkg://"))))
    return Path(path.removeprefix("file://"))


def snapshot_config(sweep: Path) -> list[Path]:
    """The running Hydra's own config folders (provider ``main``, ``--config-dir``) copied under
    ``sweep``/conf_snapshot and the loader pointed at the copies; the copies."""
    from hydra._internal.config_repository import ConfigRepository
    from hydra.core.global_hydra import GlobalHydra

    loader = GlobalHydra.instance().hydra.config_loader
    copies = []
    for k, element in enumerate(loader.config_search_path.get_path()):
        if element.provider not in ("main", "command-line") or not element.path.startswith(("pkg://", "file://")):
            continue
        target = sweep / SNAPSHOT / f"{k}_{element.provider}"
        shutil.copytree(_folder(element.path), target, ignore=shutil.ignore_patterns("__pycache__", "*.py", "*.pyc"),
                        dirs_exist_ok=True)
        element.path = f"file://{target.resolve()}"
        copies.append(target)
    loader.repository = ConfigRepository(config_search_path=loader.config_search_path)
    return copies


def _readable(path: Path) -> dict:
    """A job's JSON file; empty when it is unreadable (the summary says so, the sweep's exit code stands)."""
    try:
        return load_mapping(path)
    except (OSError, UnreadableFile):
        return {}


class SweepSummary(Callback):
    """Snapshots the config when a multirun starts; writes ``sweep_summary.json`` when it ends and
    keeps it for the exit code."""

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        copies = snapshot_config(Path(config.hydra.sweep.dir))
        log.info("sweep: its jobs compose from the config as launched: %s", ", ".join(map(str, copies)))

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep = Path(config.hydra.sweep.dir)
        jobs = sorted(filter(None, (_job(p.parent.parent) for p in sweep.glob("**/.hydra/hydra.yaml"))),
                      key=lambda j: j["job"])
        failed = [j for j in jobs if j["status"] not in ("complete",)]
        summary = {"sweep_dir": str(sweep), "jobs": jobs, "failed": [j["job"] for j in failed]}
        (sweep / SUMMARY).write_text(json.dumps(summary, indent=1) + "\n")
        summary["path"] = str(sweep / SUMMARY)
        summary["bad_input_only"] = bool(failed) and all(j["status"] == "bad input" for j in failed)
        ended.append(summary)
        log.info("sweep: %d of %d jobs complete; %s", len(jobs) - len(failed), len(jobs), sweep / SUMMARY)


def failure_line() -> tuple[str, int] | None:
    """The one line and exit code for the sweeps of this process that had failed jobs, or None."""
    failed = [(s, j) for s in ended for j in s["jobs"] if j["job"] in s["failed"]]
    if not failed:
        return None
    total = sum(len(s["jobs"]) for s in ended)
    shared = set.intersection(*(set(j["overrides"]) for s in ended for j in s["jobs"]))  # name jobs by what varies

    def name(job: dict) -> str:
        return " ".join(o for o in job["overrides"] if o not in shared) or "no overrides"

    jobs = "; ".join(f"#{j['job']} ({name(j)}): {j.get('error', j['status'])}" for _, j in failed)
    code = 2 if all(s["bad_input_only"] for s in ended if s["failed"]) else 1
    return f"{len(failed)} of {total} sweep jobs failed: {jobs} (summary: {ended[-1]['path']})", code
