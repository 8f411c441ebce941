"""``task=ui_links``: where to click in the MLflow UI over the store (``tracking.uri``), printed.

    python -m marl_restore task=ui_links ui.url=http://127.0.0.1:5000    # make ui does this first

Per feeder (experiment): its training-runs view, every run by name with the evaluations' ``mean_gap_pct``,
``p95_gap_pct`` and ``rejected_pct`` as columns, best mean gap first (a shared view the task writes to
the experiment, :mod:`marl_restore.tracking.links`), and per scenario set a compare page of its
evaluation runs.
"""

from __future__ import annotations

from ..config import Config
from ..tracking.links import ui_links
from ..tracking.report import open_store
from ..tracking.store import store_calls


def ui_links_task(cfg: Config) -> dict:
    uri, _ = open_store(cfg)
    with store_calls(cfg.tracking.timeout):
        experiments = ui_links(uri, cfg.ui.url)
    lines = []
    for exp in experiments:
        lines += [f"{exp['experiment']}: training runs {exp['training_runs']}",
                  f"  every run by name, evaluations' gaps in percent: {exp['gaps']}"]
        lines += [f"  compare {len(c['runs'])} evaluations on {c['scenario_set']}: {c['link']}" for c in exp["compare"]]
    print("\n".join(lines or [f"no runs in {uri} yet"]), flush=True)
    return {"task": "ui_links", "tracking_uri": uri, "experiments": experiments, "status": "complete"}
