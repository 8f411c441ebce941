"""The current standings, read from the store: per feeder and held-out scenario set (the test split of
a scenario distribution: its seed and count), the newest FINISHED ``task=evaluate`` run of each policy,
the set's optimum and baselines beside its learned policies. ``task=report`` writes them to
``standings.md`` and, with ``report.readme=true``, into README.md between the marker lines.
"""

from __future__ import annotations

import statistics
from collections import Counter
from pathlib import Path

from ..errors import ConfigError
from .evaluation import FEEDER_SETTINGS, EvaluationRecord, scenario_rows

BEGIN, END = "<!-- standings:begin -->", "<!-- standings:end -->"
SET_PARAMS = ("scenarios.split", "scenarios.seed", "scenarios.count")


def held_out(run: EvaluationRecord) -> bool:
    """A run on the test split of a scenario distribution (not the spec's one fixed case)."""
    return run.params.get("scenarios.split") == "test" and run.scenario_kind not in ("", "fixed")


def scenario_set(run: EvaluationRecord) -> tuple:
    """What makes two evaluations' scenarios the same: the feeder, its settings, the distribution, the
    split, seed and count."""
    keys = sorted(k for k in run.params if k.startswith("scenario.") or k in SET_PARAMS or k in FEEDER_SETTINGS)
    return (run.feeder, *((k, run.params[k]) for k in keys))


def set_label(run: EvaluationRecord) -> str:
    p = run.params
    return (f"{p.get('scenario.kind', '?')} scenarios, {p.get('scenarios.split', '?')} split, seed "
            f"{p.get('scenarios.seed', '?')}, {p.get('scenarios.count', '?')} scenarios")


def policy_label(client, run: EvaluationRecord, names: dict[str, str]) -> str:
    """A baseline by name; a learned policy by its training run's experiment name and seed (the run id
    (the evaluation run's name of it and the run id when the store does not hold the training run, or
    ``policy=``), and its execution recipe."""
    if not run.learned:
        return run.policy
    trained = run.tags.get("trained_run_id")
    if trained and trained not in names:
        from mlflow.exceptions import MlflowException

        try:
            info = client.get_run(trained)
            names[trained] = f"{info.info.run_name} seed {info.data.tags.get('seed', '?')}"
        except MlflowException:  # the training run is in another store: the evaluation's own name of it
            name = run.tags.get("mlflow.runName", "").split(" · ")[0]
            names[trained] = f"{name} (run {trained[:8]})" if name else f"run {trained[:8]}"
    recipe = f", execution={run.tags['execution']}" if run.tags.get("execution") else ""
    return f"learned {names[trained] if trained else run.policy}{recipe}"


def newest(runs: list[EvaluationRecord]) -> dict[tuple, EvaluationRecord]:
    """The newest held-out run per (scenario set, policy)."""
    out = {}
    for run in sorted((r for r in runs if held_out(r)), key=lambda r: (r.start_time, r.run_id)):
        out[scenario_set(run), run.identity] = run
    return out


def _row(policy: str, run: EvaluationRecord, scenarios: list[dict] | None) -> dict:
    m = run.metrics
    statuses = Counter(s.get("optimum_status") for s in scenarios) if scenarios is not None else None
    return {"policy": policy, "learned": run.learned, "run_id": run.run_id, "scenarios": m.get("scenarios"),
            "mean_gap": m.get("mean_gap"), "p95_gap": m.get("p95_gap"), "rejected_share": m.get("rejected_share"),
            "violations": m.get("violations"), "decision_seconds": m.get("decision_seconds_mean"),
            "optimal": statuses["optimal"] if statuses is not None else None,
            "bounded": statuses["bounded"] if statuses is not None else None}


def _optimum_row(rows: list[dict], scenarios: dict[str, list[dict] | None]) -> dict:
    """The set's optimum: gap 0 by definition, the proof statuses of the newest run that logged them, the
    mean seconds of the optima its runs solved afresh (``cached``: every logged one read from the cache)."""
    logged = [r for r in rows if r["optimal"] is not None]
    fresh = [float(s["optimum_seconds"]) for r in rows for s in scenarios.get(r["run_id"]) or []
             if s.get("optimum_cached") == "False" and s.get("optimum_seconds")]
    return {"policy": "optimum", "learned": False, "run_id": None, "scenarios": max(r["scenarios"] or 0 for r in rows),
            "mean_gap": 0.0, "p95_gap": 0.0, "rejected_share": None, "violations": None,
            "decision_seconds": statistics.fmean(fresh) if fresh else None, "cached": bool(logged) and not fresh,
            "optimal": logged[-1]["optimal"] if logged else None, "bounded": logged[-1]["bounded"] if logged else None}


def standings(client, runs: list[EvaluationRecord], folder: Path) -> list[dict]:
    """One entry per scenario set (feeder, label, rows): the optimum, every baseline evaluated on any of
    the feeder's sets (``missing`` where not on this one), then the learned policies."""
    chosen = newest(runs)
    names: dict[str, str] = {}
    by_set: dict[tuple, list[EvaluationRecord]] = {}
    for (key, _), run in chosen.items():
        by_set.setdefault(key, []).append(run)
    baselines = {(run.feeder, run.policy) for run in chosen.values() if not run.learned}
    out = []
    for key in sorted(by_set):
        members = sorted(by_set[key], key=lambda r: (r.start_time, r.run_id))
        scenarios = {r.run_id: scenario_rows(client, r.run_id, folder) for r in members}
        rows = [_row(policy_label(client, r, names), r, scenarios[r.run_id]) for r in members]
        feeder = members[0].feeder
        present = {r["policy"] for r in rows if not r["learned"]}
        missing = [{"policy": name, "learned": False, "missing": True} for f, name in sorted(baselines)
                   if f == feeder and name not in present]
        ordered = ([_optimum_row(rows, scenarios)] + sorted([r for r in rows if not r["learned"]] + missing,
                                                            key=lambda r: r["policy"])
                   + sorted((r for r in rows if r["learned"]), key=lambda r: r["policy"]))
        out.append({"feeder": feeder, "label": set_label(members[0]), "rows": ordered})
    return out


def _num(value, digits: int, scale: float = 1.0) -> str:
    return "missing" if value is None else f"{scale * value:.{digits}f}"


def _cells(row: dict) -> list[str]:
    if row.get("missing"):
        return [row["policy"]] + ["missing"] * 8
    statuses = "missing" if row["optimal"] is None else f"{row['optimal']} / {row['bounded']}"
    seconds = "cached" if row.get("cached") else _num(row["decision_seconds"], 3)
    optimum = row["policy"] == "optimum"
    return [row["policy"], _num(row["scenarios"], 0), _num(row["mean_gap"], 2, 100.0), _num(row["p95_gap"], 2, 100.0),
            "" if optimum else _num(row["rejected_share"], 2, 100.0), "" if optimum else _num(row["violations"], 0),
            statuses, seconds, f"`{row['run_id'][:8]}`" if row["run_id"] else ""]


TERMS = (
    "Every FINISHED `task=evaluate` run on a test split in the store, the newest per policy and scenario set; a "
    "set is the feeder (and its settings), the scenario distribution, its seed and count, so every row of a "
    "table ran on the same scenarios. **Gap**: 1 − restored weighted / the scenario's optimum weighted (against "
    "the best known answer where the optimum is `bounded`), mean and 95th percentile over the scenarios. "
    "**Refused**: rejected joint actions, % of steps. **Violations**: executed states violating a limit. "
    "**Optimum optimal / bounded**: scenarios whose optimum is proven / only bounded (the MILP's time "
    "budget ended first). **Decision (s)**: mean seconds per scenario the policy spent deciding; for the "
    "optimum, the mean seconds of the optima its runs solved (`cached`: all read from the optimum cache). "
    "A baseline evaluated on another of the feeder's sets but not this one is `missing`.")


def standings_markdown(sets: list[dict], uri: str) -> str:
    parts = ["# Standings on the held-out test split\n",
             "Generated by `python -m marl_restore task=report report.dir=docs/results` (add `report.readme=true` "
             f"to copy the table into README.md) from the MLflow store `{uri}`; do not edit by hand.\n", TERMS, ""]
    if not sets:
        parts.append("No test-split evaluation run in the store: run `python -m marl_restore task=evaluate "
                     "scenario=random policy=greedy` (and the other policies) first.\n")
    feeder = None
    for entry in sets:
        if entry["feeder"] != feeder:
            feeder = entry["feeder"]
            parts.append(f"## {feeder}\n")
        parts += [f"{entry['label']}:\n", "| Policy | Scenarios | Mean gap (%) | p95 gap (%) | Refused (%) | "
                  "Violations | Optimum optimal / bounded | Decision (s) | Run |", "|---|---|---|---|---|---|---|---|---|"]
        parts += ["| " + " | ".join(_cells(row)) + " |" for row in entry["rows"]]
        parts.append("")
    return "\n".join(parts) + "\n"


def readme_table(sets: list[dict]) -> str:
    """The compact table for README.md: feeder (and its set when it has several), policy, mean, p95,
    refused; then where the full tables are."""
    per_feeder = Counter(entry["feeder"] for entry in sets)
    lines = ["Held-out test split, each scenario against its own optimum (the best known answer where it is "
             "`bounded`): mean and 95th percentile of the gap to it, share of steps the power-flow check refused.",
             "", "| Feeder | Policy | Mean gap (%) | p95 gap (%) | Refused (%) |", "|---|---|---|---|---|"]
    for entry in sets:
        feeder = entry["feeder"] + (f" ({entry['label']})" if per_feeder[entry["feeder"]] > 1 else "")
        for row in entry["rows"]:
            refused = "" if row["policy"] == "optimum" else _num(row.get("rejected_share"), 2, 100.0)
            lines.append(f"| {feeder} | {row['policy']} | {_num(row.get('mean_gap'), 2, 100.0)} | "
                         f"{_num(row.get('p95_gap'), 2, 100.0)} | {refused} |")
    lines += ["", "Generated by `python -m marl_restore task=report report.dir=docs/results report.readme=true` "
              "from the evaluation runs in the store; every column, the optimum's statuses and the runs in "
              "[docs/results/standings.md](docs/results/standings.md)."]
    return "\n".join(lines)


def readme_parts(path: Path) -> tuple[str, str]:
    """README.md up to its begin marker line and from its end marker line (a ConfigError without them)."""
    if not path.is_file():
        raise ConfigError(f"report.readme: no README.md in {path.parent.resolve()}")
    lines = path.read_text().splitlines(keepends=True)
    marks = [i for i, line in enumerate(lines) if line.strip() in (BEGIN, END)]
    if len(marks) != 2 or lines[marks[0]].strip() != BEGIN:
        raise ConfigError(f"report.readme: {path} needs one line `{BEGIN}` and, below it, one line `{END}`")
    return "".join(lines[:marks[0] + 1]), "".join(lines[marks[1]:])


def rewrite_readme(path: Path, table: str) -> Path:
    """Replace what lies between README's marker lines with ``table``."""
    head, tail = readme_parts(path)
    path.write_text(head + table + "\n" + tail)
    return path
