"""Summary table rebuilt from the MLflow store: medians over seeds per experiment (Table I style).

    python -m marl_restore task=report report.feeders=[ieee13]

Only FINISHED runs count (their ``final/*`` metrics), grouped by run name and the config that matters
(a hash of the logged params minus the seed and paths); a seed run twice with one config counts once. A RUNNING run is listed apart: still running
when the process its ``host``/``pid``/``pid_started`` tags name is alive on this host, skipped as
stale when it is gone (a SIGKILLed run stays RUNNING: MLflow cannot end it), and "elsewhere" when it
ran on another host, where this process cannot tell.
"""

from __future__ import annotations

import hashlib
import json
import logging
import statistics

from mlflow.tracking import MlflowClient

from ..config import Config
from .store import check_store, process_alive, tracking_uri

log = logging.getLogger(__name__)

COLUMNS = ("restored_pct_of_generation", "episodes", "optimality_gap", "episodes_to_converge", "violations_train",
           "violations_eval", "train_seconds", "solution_seconds")


# params that do not change what a run learns: where things are, how they are shown, the seed (a group's axis)
NOT_CONFIG = ("seed", "train.resume", "train.progress", "train.log_every", "train.torch_threads", "train.objective",
              "train.solution_repeats", "tracking.", "feeders.", "optimum.cache")


def config_hash(params: dict[str, str]) -> str:
    """SHA-256 of a run's logged config minus the seed and paths: runs with the same hash pool over seeds."""
    kept = {k: v for k, v in params.items() if not any(k == n or (n.endswith(".") and k.startswith(n)) for n in NOT_CONFIG)}
    return hashlib.sha256(json.dumps(kept, sort_keys=True).encode()).hexdigest()


def summarize(client: MlflowClient, feeder: str) -> list[dict]:
    """One row per experiment name and config (:func:`config_hash`), each seed counted once."""
    experiment = client.get_experiment_by_name(feeder)
    if experiment is None:
        return []
    runs = client.search_runs([experiment.experiment_id], "attributes.status = 'FINISHED'", max_results=5000,
                              order_by=["attributes.start_time DESC"])
    groups: dict[tuple[str, str], dict[str, object]] = {}
    for run in runs:  # newest first: a seed run again with the same config counts once, its newest run
        groups.setdefault((run.info.run_name, config_hash(run.data.params)), {}).setdefault(run.data.tags.get("seed"), run)
    names = [name for name, _ in groups]
    rows = []
    for (name, digest), by_seed in sorted(groups.items()):
        group = list(by_seed.values())
        label = name if names.count(name) == 1 else f"{name} [config {digest[:8]}]"
        row = {"feeder": feeder, "experiment": label, "config": digest, "runs": len(group),
               "seeds": sorted(by_seed, key=lambda s: (len(str(s)), str(s)))}
        for col in COLUMNS:
            values = [r.data.metrics[f"final/{col}"] for r in group if f"final/{col}" in r.data.metrics]
            row[col] = statistics.median(values) if values else None
            row[f"{col}_min"] = min(values) if values else None
            row[f"{col}_max"] = max(values) if values else None
        # A run that never reached the target gap has no episodes_to_converge.
        row["converged_runs"] = sum("final/episodes_to_converge" in r.data.metrics for r in group)
        rows.append(row)
    return rows


def unfinished(client: MlflowClient, feeder: str) -> dict[str, list[str]]:
    """The feeder's RUNNING runs by whether their process lives: ``running``, ``stale`` (gone) or
    ``elsewhere`` (another host: cannot tell)."""
    experiment = client.get_experiment_by_name(feeder)
    out = {"running": [], "stale": [], "elsewhere": []}
    if experiment is not None:
        for run in client.search_runs([experiment.experiment_id], "attributes.status = 'RUNNING'", max_results=5000):
            alive = process_alive(run.data.tags)
            out["elsewhere" if alive is None else "running" if alive else "stale"].append(run.info.run_id)
    return out


def format_table(rows: list[dict]) -> str:
    """Medians, with [min, max] over seeds where it matters."""
    head = ("| experiment | runs | episodes | restored % | gap | episodes to converge | violations train/eval "
            "| train s | solution s |")
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        def f(key, fmt, spread=False):
            if r[key] is None:
                return "n/a"
            text = format(r[key], fmt)
            return f"{text} [{r[key + '_min']:{fmt}}, {r[key + '_max']:{fmt}}]" if spread and r["runs"] > 1 else text
        lines.append(f"| {r['experiment']} | {r['runs']} | {f('episodes', '.0f')} | "
                     f"{f('restored_pct_of_generation', '.2f', True)} | {f('optimality_gap', '.4f', True)} | "
                     f"{f('episodes_to_converge', '.0f')} ({r['converged_runs']}/{r['runs']}) | "
                     f"{f('violations_train', '.0f', True)}/{f('violations_eval', '.0f')} | "
                     f"{f('train_seconds', '.1f', True)} | {f('solution_seconds', '.4f', True)} |")
    return "\n".join(lines)


def report_task(cfg: Config) -> dict:
    uri = tracking_uri(cfg)
    check_store(cfg)
    client = MlflowClient(tracking_uri=uri)
    rows = [row for feeder in cfg.report.feeders for row in summarize(client, feeder)]
    log.info("medians over seeds (finished runs only):")
    log.info(format_table(rows))
    runs = {k: [r for feeder in cfg.report.feeders for r in unfinished(client, feeder)[k]]
            for k in ("running", "stale", "elsewhere")}
    for key, text in (("running", "still running (process alive), not counted"),
                      ("stale", "skipped: RUNNING but their process is gone (killed)"),
                      ("elsewhere", "RUNNING on another host (cannot tell if alive), not counted")):
        if runs[key]:
            log.info(f"{len(runs[key])} run(s) {text}: {', '.join(runs[key])}")
    return {"task": "report", "tracking_uri": uri, "rows": rows, **runs, "status": "complete"}
