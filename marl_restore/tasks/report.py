"""``task=report``: Table I, figures and report.csv from the MLflow store (``tracking.uri``), and the
standings on the held-out test split (``report.standings``, ``report.readme``)."""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

from ..config import Config
from ..errors import ConfigError
from ..results import run_dir
from ..tracking import table
from ..tracking.evaluation import evaluation_runs
from ..tracking.report import (build_cases, finished_runs, flat, markdown, open_store, run_results, unfinished,
                               write_csv)
from ..tracking.standings import readme_parts, readme_table, rewrite_readme, standings, standings_markdown
from ..tracking.store import store_calls, uri_key

log = logging.getLogger(__name__)


def report_task(cfg: Config) -> dict:
    if cfg.report.readme:
        readme_parts(Path("README.md"))  # its markers are there before any work
    uri, client = open_store(cfg)
    feeders = cfg.report.feeders
    with store_calls(cfg.tracking.timeout):
        runs, superseded = finished_runs(client, feeders)
        evaluations = evaluation_runs(client, feeders)
        if not runs and not evaluations:
            raise ConfigError(f"{uri_key(cfg)}: the MLflow store {uri} holds no FINISHED training or evaluation run "
                              f"in the experiment(s) {', '.join(feeders)} (report.feeders)")
        groups: dict[tuple[str, str], list[table.RunRecord]] = {}
        for run in runs:
            groups.setdefault((run.feeder, run.experiment), []).append(run)
        rows = {key: table.summarize(*key, rs) for key, rs in groups.items()}
        out = Path(cfg.report.dir) if cfg.report.dir else run_dir()
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="marl_restore_report_") as tmp:
            results = {r.run_id: run_results(client, r.run_id, Path(tmp)) for r in runs}
            cases, figures, notes = build_cases(cfg, client, groups, results, evaluations, Path(tmp), out)
            sets = standings(client, evaluations, Path(tmp)) if cfg.report.standings else None
        pending = {k: [r for feeder in feeders for r in unfinished(client, feeder)[k]]
                   for k in ("running", "stale", "elsewhere")}
    notes += table.config_differences(groups)
    if superseded:
        notes.append(f"{superseded} older FINISHED run(s) of an experiment and seed left out (the latest counts)")
    for key, text in (("running", "still running (process alive), not counted"),
                      ("stale", "skipped: RUNNING but their process is gone (killed)"),
                      ("elsewhere", "RUNNING on another host (cannot tell if alive), not counted")):
        if pending[key]:
            notes.append(f"{len(pending[key])} run(s) {text}: {', '.join(pending[key])}")
    (out / "report.md").write_text(markdown(cfg, uri, runs, rows, cases, figures, notes))
    write_csv(table.csv_rows(rows, runs, cases, feeders), out / "report.csv")
    written = {}
    if sets is not None:
        written["standings_file"] = str(out / "standings.md")
        (out / "standings.md").write_text(standings_markdown(sets, uri))
        if cfg.report.readme:
            written["readme_file"] = str(rewrite_readme(Path("README.md"), readme_table(sets)))
    missing = [table.experiment_name(*c) for c in table.table1_cells(feeders) if (c[0], table.experiment_name(*c))
               not in rows]
    for note in notes:
        log.info(note)
    log.info(f"report: {out / 'report.md'} ({len(runs)} runs, {len(rows)} experiments, {len(missing)} of "
             f"{4 * len(feeders)} Table I experiments missing, {len(figures)} figures"
             + (f"; standings: {len(sets)} scenario set(s) in {out / 'standings.md'})" if sets is not None else ")"))
    return {"task": "report", "tracking_uri": uri, "dir": str(out), "rows": [flat(r) for r in rows.values()],
            "missing": missing, "cases": cases, "figures": [p.name for p in figures], **pending,
            "standings": sets, **written, "status": "complete"}
