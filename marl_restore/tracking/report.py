"""``task=report``: the paper's Table I, training curves and execution results, rebuilt from any MLflow
store into a report folder (``report.dir``, default the Hydra run directory).

    python -m marl_restore task=report tracking.uri=sqlite:///$PWD/mlflow.db report.dir=docs/results

The folder holds ``report.md`` (Table I beside the paper's values, the optimum and the greedy baseline
per case, how each experiment trained), ``report.csv`` (every number of it, long format),
``training_<feeder>.png`` (cumulative reward per episode over seeds), ``execution_<feeder>.png``
(restored kW per step), ``map_<feeder>.png`` (the feeder map of a final state) and ``standings.md``
(the held-out test split: :mod:`.standings`).

Runs are grouped by MLflow experiment (feeder), run name (the config's ``experiment_name``) and seed;
of several FINISHED runs of one seed the latest counts. A RUNNING run is listed apart: still running
when the process its ``host``/``pid``/``pid_started`` tags name is alive on this host, skipped as
stale when it is gone (a SIGKILLed run stays RUNNING: MLflow cannot end it), and "elsewhere" when it
ran on another host, where this process cannot tell. Every figure is read from what runs logged:
training runs' metrics and results.json, and for the baselines the ``task=evaluate`` runs of the
case (``scenario=fixed``, the same feeder settings); a figure no run logged is ``missing``. Only the
map and the post-outage point of the execution plot build the case's grid (from the run's config).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
from pathlib import Path

from mlflow.tracking import MlflowClient

from ..config import RUN_ONLY, Config, matches
from ..errors import ConfigError
from ..safe_load import UnreadableFile, load_mapping
from . import table
from .evaluation import EvaluationRecord, same_case, scenario_rows
from .provenance import process_alive
from .store import check_store, tracking_uri, uri_key

log = logging.getLogger(__name__)


def open_store(cfg: Config) -> tuple[str, MlflowClient]:
    """The store to read, or a ConfigError: a sqlite file that does not exist is not created."""
    uri = tracking_uri(cfg)
    if uri.startswith("sqlite:///") and not Path(uri.removeprefix("sqlite:///")).is_file():
        raise ConfigError(f"{uri_key(cfg)}: no MLflow store at {uri.removeprefix('sqlite:///')}")
    check_store(cfg)
    return uri, MlflowClient(tracking_uri=uri)


# params that do not change what a run learns: where things are, how they are shown, the seed (a group's axis)
NOT_CONFIG = ("seed", "optimum.") + RUN_ONLY


@functools.cache
def _base_params() -> dict[str, str]:
    from ..config import compose
    from .store import training_params

    return training_params(compose())


def config_hash(params: dict[str, str]) -> str:
    """SHA-256 of a run's logged config minus the seed, paths and optimum options, and minus keys at
    today's base default (so a key added to the schema since a run does not split it from newer runs):
    runs with the same hash pool over seeds."""
    base = _base_params()
    kept = {k: v for k, v in params.items() if base.get(k) != v
            and not matches(k, NOT_CONFIG)}
    return hashlib.sha256(json.dumps(kept, sort_keys=True).encode()).hexdigest()


def finished_runs(client: MlflowClient, feeders: list[str]) -> tuple[list[table.RunRecord], int]:
    """The FINISHED runs of the feeders' experiments, the latest per (feeder, run name, config, seed), and
    how many older ones that left out. Runs of one name with another config (:func:`config_hash`) are
    another experiment: the config of the name's newest run keeps the name, others get ``[config <hash>]``."""
    latest: dict[tuple, table.RunRecord] = {}
    total = 0
    for feeder in feeders:
        experiment = client.get_experiment_by_name(feeder)
        if experiment is None:
            continue
        for run in client.search_runs([experiment.experiment_id], "attributes.status = 'FINISHED'", max_results=50000):
            tags = run.data.tags
            if tags.get("task") == "evaluate":  # task=evaluate's runs (tracking/evaluation.py): not training
                continue
            seed = int(tags["seed"]) if tags.get("seed", "").isdigit() else -1
            metrics = {k.removeprefix("final/"): v for k, v in run.data.metrics.items() if k.startswith("final/")}
            record = table.RunRecord(run.info.run_id, feeder, run.info.run_name, seed, run.info.start_time,
                                     metrics, dict(tags), dict(run.data.params))
            total += 1
            key = (feeder, record.experiment, config_hash(record.params), seed)
            if key not in latest or record.start_time > latest[key].start_time:
                latest[key] = record
    newest: dict[tuple, tuple[int, str]] = {}  # (feeder, name) -> (start time, config) of its newest run
    for (feeder, name, digest, _), record in latest.items():
        newest[feeder, name] = max(newest.get((feeder, name), (0, "")), (record.start_time, digest))
    for (feeder, name, digest, _), record in latest.items():
        if newest[feeder, name][1] != digest:
            record.experiment = f"{name} [config {digest[:8]}]"
    return list(latest.values()), total - len(latest)


def unfinished(client: MlflowClient, feeder: str) -> dict[str, list[str]]:
    """The feeder's RUNNING runs by whether their process lives: ``running``, ``stale`` (gone) or
    ``elsewhere`` (another host: cannot tell)."""
    experiment = client.get_experiment_by_name(feeder)
    out = {"running": [], "stale": [], "elsewhere": []}
    if experiment is not None:
        for run in client.search_runs([experiment.experiment_id], "attributes.status = 'RUNNING'", max_results=5000):
            if run.data.tags.get("task") == "evaluate":
                continue
            alive = process_alive(run.data.tags)
            out["elsewhere" if alive is None else "running" if alive else "stale"].append(run.info.run_id)
    return out


def run_file(client: MlflowClient, run_id: str, name: str, folder: Path) -> Path | None:
    """A run's artifact downloaded into ``folder/<run_id>/``; None when the run has none by that name."""
    try:
        return Path(client.download_artifacts(run_id, name, str(folder / run_id)))
    except Exception:  # MLflow raises several types for an absent artifact
        return None


def run_results(client: MlflowClient, run_id: str, folder: Path) -> dict | None:
    path = run_file(client, run_id, "results.json", folder)
    try:
        return load_mapping(path) if path else None
    except (OSError, UnreadableFile):
        return None


def case_grid(cfg: Config, client: MlflowClient, run: table.RunRecord, folder: Path):
    """(the grid a run trained on: its logged config's feeder section, this machine's feeder files; None
    and why when the run's config is absent or unreadable)."""
    from omegaconf.errors import OmegaConfBaseException

    from ..config import FeederConfig, merged
    from ..grid import RestorationGrid

    path = run_file(client, run.run_id, "config.yaml", folder)
    if path is None:
        return None, f"run {run.run_id} logged no config.yaml"
    try:  # only its feeder section: keys elsewhere in the schema may have changed since the run
        logged = load_mapping(path)
        feeder = merged(FeederConfig, f"{path}: feeder.", dataclasses.asdict(cfg.feeder), logged["feeder"])
    except (OSError, KeyError, TypeError, OmegaConfBaseException, ConfigError, UnreadableFile) as exc:
        return None, f"the config.yaml of run {run.run_id} has no usable feeder section ({exc})"
    return RestorationGrid.from_config(dataclasses.replace(cfg, feeder=feeder)), None


def logged_baseline(client: MlflowClient, evaluations: list[EvaluationRecord], run: table.RunRecord, policy: str,
                    available_kw: float | None, folder: Path) -> dict | None:
    """The newest ``task=evaluate policy=<policy> scenario=fixed`` run on a training run's case, as it logged
    it (restored load from its scenarios.csv); None when the store holds none."""
    matches = [e for e in evaluations if e.feeder == run.feeder and e.policy == policy and e.scenario_kind == "fixed"
               and same_case(e, run.params)]
    if not matches:
        return None
    evaluation = matches[-1]
    row = (scenario_rows(client, evaluation.run_id, folder) or [{}])[0]  # scenario=fixed: the one case
    weighted, rated = (float(row[k]) if row.get(k) else None for k in ("restored_weighted", "restored_rated_kw"))
    return {"run_id": evaluation.run_id, "restored_weighted": weighted, "restored_rated_kw": rated,
            "restored_pct_of_generation": 100 * rated / available_kw if rated is not None and available_kw else None,
            "gap": evaluation.metrics.get("mean_gap"), "seconds": evaluation.metrics.get("solution_seconds_mean")}


def case_summary(runs: list[table.RunRecord], results: dict[str, dict | None]) -> dict:
    """A feeder's case as its runs logged it: available generation, the optimum and its method."""
    def mean(key):
        values = [r.metrics[key] for r in runs if key in r.metrics]
        return sum(values) / len(values) if values else None

    kws = [float(r.tags["available_kw"]) for r in runs if r.tags.get("available_kw")]
    def logged(key):
        return sorted({results[r.run_id].get(key) for r in runs if results.get(r.run_id)} - {None})

    bounds = logged("optimum_upper_bound_weighted")
    return {"available_kw": kws[0] if kws else None, "optimum_weighted": mean("optimum_weighted"),
            "optimum_rated_kw": mean("optimum_rated_kw"), "optimum_pct_of_generation": mean("optimum_pct_of_generation"),
            "method": ", ".join(logged("method")) or None, "status": ", ".join(logged("optimum_status")) or None,
            "upper_bound_weighted": bounds[-1] if bounds else None}


def curves(client: MlflowClient, runs: list[table.RunRecord]) -> list[list[float]]:
    """Each run's ``train/return`` per episode (the cumulative reward of the episode)."""
    out = []
    for run in sorted(runs, key=lambda r: r.seed):
        history = sorted(client.get_metric_history(run.run_id, "train/return"), key=lambda m: m.step)
        if history:
            out.append([m.value for m in history])
    return out


def feeder_figures(client, feeder: str, groups: dict[tuple[str, str], list[table.RunRecord]],
                   results: dict, case: dict, grid, out: Path) -> list[Path]:
    """Training curves, execution per step and the map of the masked multi-agent final state."""
    from ..viz.report_figures import execution_plot, training_curves

    cells = [(m, s, groups.get((feeder, table.experiment_name(feeder, m, s)), [])) for m, s in ((True, False),
             (False, False), (True, True), (False, True))]
    panels = {"multi-agent": {}, "single agent": {}}
    for masked, single, runs in cells:
        panels["single agent" if single else "multi-agent"][masked] = curves(client, runs)
    paths = [training_curves(panels, out / f"training_{feeder}.png", f"{feeder}: cumulative reward per episode")]
    post = grid.evaluate(grid.post_outage_state).restored_kw if grid is not None else 0.0
    series, finals = {}, {}
    for style, (masked, single, runs) in enumerate(cells):
        if not runs:
            continue
        rep = table.representative(runs)
        res = results.get(rep.run_id) or {}
        if res.get("sequence"):
            label = f"{'single' if single else 'multi'}-agent, {'with' if masked else 'without'} mask (seed {rep.seed})"
            series[label] = (style, [post] + [s["restored_kw"] for s in res["sequence"]])
            finals.setdefault("map", (rep, res))
    if series and case.get("available_kw"):
        paths.append(execution_plot(series, case["available_kw"], case.get("optimum_rated_kw"),
                                    out / f"execution_{feeder}.png", f"{feeder}: restored load per step (OpenDSS)",
                                    "best known (bounded)" if case.get("status") == "bounded" else "optimum"))
    if grid is not None and "map" in finals:
        paths.append(final_map(grid, *finals["map"], out / f"map_{feeder}.png"))
    return paths


def final_map(grid, run: table.RunRecord, results: dict, path: Path) -> Path:
    from ..viz.maps import draw_feeder_map

    closed = set(results.get("closed_breakers", []))
    state = tuple(int(b in closed) for b in grid.breaker_names)
    title = (f"{run.feeder}: final state of {run.experiment} (seed {run.seed}), "
             f"{results.get('restored_rated_kw', 0):.0f} kW rated restored (bold: energized)")
    return draw_feeder_map(grid, state, path, title=title)


def markdown(cfg: Config, uri: str, runs: list, rows: dict, cases: dict, figures: list[Path],
             notes: list[str]) -> str:
    feeders = cfg.report.feeders
    others = [f"- `{f}/{e}`: {r['runs']} run(s), gap {table.cell(r['stats']['optimality_gap'], 2, 100.0)} %"
              for (f, e), r in sorted(rows.items()) if (f, e) not in
              {(c[0], table.experiment_name(*c)) for c in table.table1_cells(feeders)}]
    parts = [f"# Table I reproduced from an MLflow store\n\nStore: `{uri}`; FINISHED runs only, the latest per "
             "experiment and seed; mean ± sample standard deviation over seeds.\n",
             "## Table I: solution time and restored load\n", table.table1_markdown(rows, feeders), "",
             table.convergence_text(runs), "", REPORT_TERMS, "## Optimum and greedy baseline per case\n",
             table.cases_markdown(cases, feeders), "", GREEDY_TERMS,
             *[f"- {n}" for n in table.paper_notes(cases)], "", "## Training\n",
             table.training_markdown(rows, feeders), "", "## Figures\n"]
    parts += [f"![{p.stem}]({p.name})\n" for p in figures] or ["No figures: no Table I runs in the store.\n"]
    if others:
        parts += ["## Other experiments in the store (not in Table I)\n", *others, ""]
    if notes:
        parts += ["## Notes\n", *[f"- {n}" for n in notes], ""]
    return "\n".join(parts) + "\n"


REPORT_TERMS = (
    "**Solution time**: the decentralized execution of the trained policy with a fresh OpenDSS solve before "
    "each joint action, median over `train.solution_repeats` timings (MLflow `final/solution_seconds`). "
    "**Restored, % of generation**: rated kW of the energized loads over the available DER kW "
    "(`final/restored_pct_of_generation`); the paper's column is its restored power over the available "
    "power. **Restored weighted**: rated kW times each load's priority weight, the objective. **Gap**: "
    "1 − restored weighted / optimum weighted (`final/optimality_gap`). The paper's values are copied from "
    "its Table I; it reports no weighted load, optimum or baseline.\n")

GREEDY_TERMS = (
    "The optimum is what the training runs logged (`final/optimum_*`) with its method and proof status: "
    "enumeration is exhaustive over breaker states; a MILP answer is `optimal` when its bound meets the "
    "OpenDSS-checked answer within 1e-4, `bounded` when the time budget ended first (the answer is feasible, "
    "nothing beats the bound; the gap columns are then against the answer, not a proven optimum). The greedy "
    "baseline (`marl_restore/policies/greedy.py`, centralized look-ahead, each state checked in OpenDSS before "
    "it is switched to) is the newest `task=evaluate scenario=fixed policy=greedy` run in the store on the same "
    "case, as it logged it (its time: the checked execution, `evaluate/solution_seconds_mean`, on the machine "
    "that ran it); `missing` when there is none.\n")


def write_csv(rows: list[dict], path: Path) -> Path:
    import csv

    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["feeder", "experiment", "seed", "quantity", "statistic", "value"])
        writer.writeheader()
        writer.writerows(rows)
    return path


def build_cases(cfg: Config, client: MlflowClient, groups: dict, results: dict, evaluations: list[EvaluationRecord],
                folder: Path, out: Path):
    """Per feeder with runs: its case (the optimum its runs logged, the logged greedy baseline), figures
    and notes."""
    cases, figures, notes = {}, [], []
    names = {(f, table.experiment_name(f, m, s)) for f, m, s in table.table1_cells(cfg.report.feeders)}
    for feeder in cfg.report.feeders:
        runs = [r for key, rs in groups.items() if key[0] == feeder for r in rs]
        if not runs:
            continue
        case = cases[feeder] = case_summary(runs, results)
        in_table = [r for key, rs in groups.items() if key in names and key[0] == feeder for r in rs]
        if not in_table:
            continue
        source = table.representative(in_table)
        case["greedy"] = logged_baseline(client, evaluations, source, "greedy", case["available_kw"], folder)
        if case["greedy"] is None:
            notes.append(f"{feeder}: greedy baseline missing: no FINISHED `task=evaluate feeder={feeder} scenario=fixed "
                         "policy=greedy` run on this case in the store")
        grid, why = case_grid(cfg, client, source, folder)
        if grid is None:
            notes.append(f"{feeder}: {why}: no map")
        figures += feeder_figures(client, feeder, groups, results, case, grid, out)
    return cases, figures, notes


def flat(row: dict) -> dict:
    """An experiment's row for results.json: counts and the mean (and sd) of every quantity."""
    out = {k: row[k] for k in ("feeder", "experiment", "runs", "seeds", "converged", "run_ids")}
    for q, s in row["stats"].items():
        out[q] = s["mean"] if s else None
        out[f"{q}_sd"] = s["sd"] if s else None
    return out
