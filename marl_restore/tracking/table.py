"""The paper's Table I rebuilt from training runs: statistics over seeds per experiment, the paper's
values beside ours, and the report's Markdown tables and long-format CSV rows. No MLflow here: the
runs arrive as :class:`RunRecord` (read by :mod:`.report`).
"""

from __future__ import annotations

import dataclasses
import math
import statistics

# Table I of the paper (marl_load_restoration.tex, "Comparison of Solution Time and Restored Load With
# and Without Invalid Action Masking"): (feeder, masked, single agent) -> (solution s, restored %), None = NC.
PAPER = {
    ("ieee13", False, True): (0.43, 98.58), ("ieee13", False, False): (0.35, 98.58),
    ("ieee13", True, True): (0.41, 98.58), ("ieee13", True, False): (0.30, 98.58),
    ("ieee123", False, True): (2.43, 91.88), ("ieee123", False, False): None,
    ("ieee123", True, True): (2.17, 96.04), ("ieee123", True, False): (1.00, 96.04),
    ("ieee8500", False, True): None, ("ieee8500", False, False): None,
    ("ieee8500", True, True): (12.27, 64.71), ("ieee8500", True, False): (2.26, 86.96),
}

# final/<quantity> metrics summarised over seeds
QUANTITIES = ("solution_seconds", "restored_pct_of_generation", "restored_weighted", "restored_rated_kw",
              "restored_kw", "optimality_gap", "optimum_weighted", "optimum_rated_kw", "optimum_pct_of_generation",
              "episodes", "episodes_to_converge", "train_seconds", "violations_train", "violations_eval",
              "rejected_eval")



def convergence_text(runs: list["RunRecord"]) -> str:
    """The report's definition of convergence, with the target gap(s) the runs trained with."""
    gaps = sorted({r.params.get("train.target_gap", "?") for r in runs})
    return ("A run **converged** when, at one of its periodic checks during training (every "
            "`train.eval_every` episodes, the decentralized policy executed without exploration), it came within "
            f"`train.target_gap` (here {', '.join(gaps)}) of the optimum's weighted restored load with no rejected "
            "joint action (MLflow metric `final/episodes_to_converge` logged). **NC**: no seed of the experiment "
            "converged; its measured values still follow in parentheses. The paper's NC means its training curve "
            "did not converge.")


@dataclasses.dataclass
class RunRecord:
    """One finished training run as the report reads it from the store."""

    run_id: str
    feeder: str  # the MLflow experiment (one per feeder)
    experiment: str  # the run name: the config's experiment_name
    seed: int
    start_time: int
    metrics: dict[str, float]  # final/<key> without the prefix
    tags: dict[str, str]
    params: dict[str, str] = dataclasses.field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return "episodes_to_converge" in self.metrics


def experiment_name(feeder: str, masked: bool, single: bool) -> str:
    """The conf/experiment name of a Table I cell (conf/study/table1.yaml runs these)."""
    return f"{feeder}_{'single_' if single else ''}{'masked' if masked else 'unmasked'}"


def table1_cells(feeders: list[str]) -> list[tuple[str, bool, bool]]:
    """(feeder, masked, single) in the paper's order: per feeder, without mask first, single agent first."""
    return [(f, m, s) for f in feeders for m in (False, True) for s in (True, False)]


def stats(values: list[float]) -> dict[str, float] | None:
    """n, mean, sample standard deviation (0 for one seed), min and max; None without values."""
    if not values:
        return None
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return {"n": len(values), "mean": statistics.fmean(values), "sd": sd, "min": min(values), "max": max(values)}


def summarize(feeder: str, experiment: str, runs: list[RunRecord]) -> dict:
    """An experiment's row: its seeds, how many converged, statistics of every final/ quantity."""
    row = {"feeder": feeder, "experiment": experiment, "runs": len(runs), "seeds": sorted(r.seed for r in runs),
           "converged": sum(r.converged for r in runs), "run_ids": [r.run_id for r in sorted(runs, key=lambda r: r.seed)]}
    row["stats"] = {q: stats([r.metrics[q] for r in runs if q in r.metrics]) for q in QUANTITIES}
    return row


def representative(runs: list[RunRecord]) -> RunRecord:
    """The seed with the median final weighted restored load (the lower one of an even count)."""
    ranked = sorted(runs, key=lambda r: (r.metrics.get("restored_weighted", -math.inf), r.seed))
    return ranked[(len(ranked) - 1) // 2]


def cell(s: dict | None, digits: int, scale: float = 1.0) -> str:
    """mean ± sd over seeds; the mean alone when every seed gave the same value."""
    if s is None:
        return "n/a"
    mean = format(scale * s["mean"], f".{digits}f")
    return mean if s["min"] == s["max"] else f"{mean} ± {scale * s['sd']:.{digits}f}"


def paper_cell(feeder: str, masked: bool, single: bool, index: int) -> str:
    if (feeder, masked, single) not in PAPER:
        return "n/a"
    value = PAPER[(feeder, masked, single)]
    return "NC" if value is None else f"{value[index]:.2f}"


def table1_markdown(rows: dict[tuple[str, str], dict], feeders: list[str]) -> str:
    """Table I: one line per feeder x mask x agents; ours (mean ± sd over seeds) beside the paper's."""
    lines = ["| Feeder | Mask | Agents | Seeds (converged) | Solution time (s) | Paper (s) | Restored, % of "
             "generation | Paper (%) | Restored weighted (kW) | Optimum weighted (kW) | Gap to optimum (%) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for feeder, masked, single in table1_cells(feeders):
        name = experiment_name(feeder, masked, single)
        head = f"| {feeder} | {'with' if masked else 'without'} | {'single' if single else 'multi'} | "
        paper_s, paper_pct = paper_cell(feeder, masked, single, 0), paper_cell(feeder, masked, single, 1)
        row = rows.get((feeder, name))
        if row is None:
            lines.append(head + f"missing (`{name}`) | missing | {paper_s} | missing | {paper_pct} | missing | "
                         "missing | missing |")
            continue
        st = row["stats"]
        values = [cell(st["solution_seconds"], 3), cell(st["restored_pct_of_generation"], 2),
                  cell(st["restored_weighted"], 1), cell(st["optimum_weighted"], 1),
                  cell(st["optimality_gap"], 2, 100.0)]
        if row["converged"] == 0:
            values = [f"NC ({v})" for v in values[:3]] + values[3:4] + [f"NC ({values[4]})"]
        lines.append(head + f"{row['runs']} ({row['converged']}) | {values[0]} | {paper_s} | {values[1]} | "
                     f"{paper_pct} | {values[2]} | {values[3]} | {values[4]} |")
    return "\n".join(lines)


def training_markdown(rows: dict[tuple[str, str], dict], feeders: list[str]) -> str:
    """How each experiment trained: episodes, convergence, time, violations."""
    lines = ["| Experiment | Seeds | Episodes | Episodes to converge (converged seeds) | Train time (s) | "
             "Violations in training | Violations / rejected in execution |", "|---|---|---|---|---|---|---|"]
    for feeder, masked, single in table1_cells(feeders):
        name = experiment_name(feeder, masked, single)
        row = rows.get((feeder, name))
        if row is None:
            lines.append(f"| `{name}` | missing | | | | | |")
            continue
        st = row["stats"]
        conv = cell(st["episodes_to_converge"], 0) if row["converged"] else "none"
        lines.append(f"| `{name}` | {', '.join(map(str, row['seeds']))} | {cell(st['episodes'], 0)} | {conv} "
                     f"({row['converged']}/{row['runs']}) | {cell(st['train_seconds'], 1)} | "
                     f"{cell(st['violations_train'], 1)} | {cell(st['violations_eval'], 1)} / "
                     f"{cell(st['rejected_eval'], 1)} |")
    return "\n".join(lines)


def optimum_label(case: dict) -> str:
    """Method and proof status; a bounded answer names its bound (it is not called an optimum)."""
    text = f"{case.get('method') or 'n/a'}, {case.get('status') or 'status not logged'}"
    if case.get("status") == "bounded" and case.get("upper_bound_weighted") is not None:
        text += f" (bound {case['upper_bound_weighted']:.1f})"
    return text


def cases_markdown(cases: dict[str, dict], feeders: list[str]) -> str:
    """Per feeder (case): the available generation, the optimum the runs logged, the greedy baseline its
    evaluation run logged (``missing`` without one)."""
    lines = ["| Feeder | Generation (kW) | Optimum weighted (kW) | Optimum, % of generation | Method, status | "
             "Greedy weighted (kW) | Greedy, % of generation | Greedy gap (%) | Greedy solution time (s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for feeder in feeders:
        c = cases.get(feeder)
        if c is None:
            lines.append(f"| {feeder} | missing | | | | | | | |")
            continue
        g = c.get("greedy")

        def num(d, key, digits, scale=1.0):
            if d is None:
                return "missing"
            return "n/a" if d.get(key) is None else f"{scale * d[key]:.{digits}f}"

        lines.append(f"| {feeder} | {num(c, 'available_kw', 0)} | {num(c, 'optimum_weighted', 1)} | "
                     f"{num(c, 'optimum_pct_of_generation', 2)} | {optimum_label(c)} | "
                     f"{num(g, 'restored_weighted', 1)} | {num(g, 'restored_pct_of_generation', 2)} | "
                     f"{num(g, 'gap', 2, 100.0)} | {num(g, 'seconds', 3)} |")
    return "\n".join(lines)


# params that do not change a run's numbers (where it logged, progress bars, where the feeder files lie)
NOT_RESULTS = ("seed", "tracking.", "train.progress", "feeders.root", "train.checkpoint_every", "train.log_every")


def config_differences(groups: dict[tuple[str, str], list[RunRecord]]) -> list[str]:
    """Experiments whose counted runs trained with different configs (other than the seed)."""
    notes = []
    for (feeder, name), runs in sorted(groups.items()):
        keys = sorted(k for k in {k for r in runs for k in r.params} if not k.startswith(NOT_RESULTS))
        differ = {k: sorted({r.params.get(k, "(absent)") for r in runs}) for k in keys}
        differ = {k: v for k, v in differ.items() if len(v) > 1}
        if differ:
            shown = "; ".join(f"{k}: {', '.join(v)}" for k, v in list(differ.items())[:5])
            notes.append(f"{feeder}/{name}: its runs differ in {len(differ)} config key(s) besides the seed ({shown})")
    return notes


def paper_notes(cases: dict[str, dict]) -> list[str]:
    """Where the paper restored more than our case's optimum allows: the cases differ."""
    notes = []
    for feeder, c in cases.items():
        best = c.get("optimum_pct_of_generation")
        paper = [v[1] for (f, _, _), v in PAPER.items() if f == feeder and v is not None]
        if best is not None and paper and max(paper) > best + 0.005:
            notes.append(f"{feeder}: the paper's {max(paper):.2f} % of generation exceeds this case's optimum "
                         f"({best:.2f} %), so the cases differ (feeder model, loads, limits, weights); compare "
                         "the gap to each one's own optimum, not the percentages.")
    return notes


def csv_rows(rows: dict[tuple[str, str], dict], runs: list[RunRecord], cases: dict[str, dict], feeders: list[str]) -> list[dict]:
    """Every number of the report, long format: feeder, experiment, seed, quantity, statistic, value."""
    out = []

    def add(feeder, experiment, seed, quantity, statistic, value):
        out.append({"feeder": feeder, "experiment": experiment, "seed": seed, "quantity": quantity,
                    "statistic": statistic, "value": value})

    for run in sorted(runs, key=lambda r: (r.feeder, r.experiment, r.seed)):
        add(run.feeder, run.experiment, run.seed, "converged", "value", int(run.converged))
        for q in QUANTITIES:
            if q in run.metrics:
                add(run.feeder, run.experiment, run.seed, q, "value", run.metrics[q])
    for (feeder, name), row in sorted(rows.items()):
        add(feeder, name, "", "converged", "count", row["converged"])
        for q, s in row["stats"].items():
            for k, v in (s or {}).items():
                add(feeder, name, "", q, k, v)
    for feeder, masked, single in table1_cells(feeders):
        name = experiment_name(feeder, masked, single)
        if (feeder, name) not in rows:
            add(feeder, name, "", "status", "missing", "")
        paper = PAPER.get((feeder, masked, single), "n/a")
        for i, q in enumerate(("solution_seconds", "restored_pct_of_generation")):
            add(feeder, name, "", q, "paper", "NC" if paper is None else "" if paper == "n/a" else paper[i])
    for feeder, c in sorted(cases.items()):
        for k, v in c.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                add(feeder, "case", "", k, "value", v)
        if c.get("greedy") is None:
            add(feeder, "greedy", "", "status", "missing", "")
        for k, v in (c.get("greedy") or {}).items():
            if isinstance(v, (int, float)):
                add(feeder, "greedy", "", k, "value", v)
    return out
