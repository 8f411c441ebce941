"""task=report on a real short sweep (IEEE13 masked and unmasked, two seeds, a few episodes) in a temporary
sqlite store: Table I and report.csv against the runs' own results, the figures, missing experiments,
and a store without runs as one error line."""

import csv
import json
import socket
import statistics
import subprocess
import sys

import matplotlib.image as mpimg
import numpy as np
import pytest

from marl_restore.config import compose
from marl_restore.errors import ConfigError
from marl_restore.tasks.report import report_task

EXPERIMENTS = ("ieee13_masked", "ieee13_unmasked")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """Four training runs as one Hydra multirun into one store, then the report (in-process)."""
    tmp = tmp_path_factory.mktemp("sweep")
    uri = f"sqlite:///{tmp}/mlflow.db"
    proc = subprocess.run([sys.executable, "-m", "marl_restore", "-m", f"+experiment={','.join(EXPERIMENTS)}",
                           "seed=0,1", "train.episodes=6", "train.eval_every=3", "train.target_gap=0.8",
                           "train.solution_repeats=1", "train.progress=false", f"tracking.uri={uri}",
                           f"hydra.sweep.dir={tmp}/multirun"], cwd=tmp, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = [json.loads(p.read_text()) for p in sorted((tmp / "multirun").glob("*/results.json"))]
    assert sorted((r["experiment"], r["seed"]) for r in runs) == [(e, s) for e in EXPERIMENTS for s in (0, 1)]
    proc = subprocess.run([sys.executable, "-m", "marl_restore", "task=evaluate", "scenario=fixed", "policy=greedy",
                           f"tracking.uri={uri}", f"hydra.run.dir={tmp}/greedy"], cwd=tmp,
                          capture_output=True, text=True, timeout=300)  # the baseline the report reads
    assert proc.returncode == 0, proc.stderr[-3000:]
    greedy = json.loads((tmp / "greedy" / "results.json").read_text())
    out = report_task(compose([f"tracking.uri={uri}", "report.feeders=[ieee13,ieee123]",
                               f"report.dir={tmp}/report"]))
    return tmp, runs, out, greedy


def table_line(md: str, feeder: str, mask: str, agents: str) -> list[str]:
    (line,) = [x for x in md.splitlines() if x.startswith(f"| {feeder} | {mask} | {agents} |")]
    return [c.strip() for c in line.strip("|").split("|")]


def mean_sd(values, digits, scale=1.0):
    mean, sd = statistics.fmean(values), statistics.stdev(values)
    text = f"{scale * mean:.{digits}f}"
    return text if min(values) == max(values) else f"{text} ± {scale * sd:.{digits}f}"


def test_table_1_holds_the_runs_numbers_beside_the_paper(sweep):
    tmp, runs, out, _ = sweep
    md = (tmp / "report" / "report.md").read_text()
    for name, mask in (("ieee13_masked", "with"), ("ieee13_unmasked", "without")):
        mine = [r for r in runs if r["experiment"] == name]
        converged = sum(r["episodes_to_converge"] is not None for r in mine)
        cells = table_line(md, "ieee13", mask, "multi")
        expected = [mean_sd([r["solution_seconds"] for r in mine], 3),
                    mean_sd([r["restored_pct_of_generation"] for r in mine], 2),
                    mean_sd([r["restored_weighted"] for r in mine], 1)]
        if converged == 0:
            expected = [f"NC ({v})" for v in expected]
        assert cells[3] == f"2 ({converged})"
        assert [cells[4], cells[6], cells[8]] == expected
        assert cells[5] == {"with": "0.30", "without": "0.35"}[mask] and cells[7] == "98.58"  # the paper's
        assert cells[9] == f"{mine[0]['optimum_weighted']:.1f}"  # the same for every seed
        gap = mean_sd([r["optimality_gap"] for r in mine], 2, 100.0)
        assert cells[10] == (gap if converged else f"NC ({gap})")
        (row,) = [r for r in out["rows"] if r["experiment"] == name]
        assert row["seeds"] == [0, 1] and row["converged"] == converged
    # experiments the store lacks are missing, never numbers; the paper's values stay beside them
    single = table_line(md, "ieee13", "with", "single")
    assert single[3] == "missing (`ieee13_single_masked`)" and single[4] == "missing" and single[5] == "0.41"
    assert table_line(md, "ieee123", "without", "multi")[4:6] == ["missing", "NC"]
    assert "ieee8500" not in md  # not asked for
    assert len(out["missing"]) == 6 and "ieee13_single_unmasked" in out["missing"]
    assert "A run **converged** when" in md


def test_nc_when_no_seed_converged():
    from marl_restore.tracking import table

    runs = [table.RunRecord(f"r{s}", "ieee123", "ieee123_unmasked", s, s, {"solution_seconds": 1.0 + s,
            "restored_pct_of_generation": 90.0 + 2 * s, "restored_weighted": 100.0, "optimum_weighted": 120.0,
            "optimality_gap": 1 / 6}, {}) for s in (0, 1, 2)]
    rows = {("ieee123", "ieee123_unmasked"): table.summarize("ieee123", "ieee123_unmasked", runs)}
    md = table.table1_markdown(rows, ["ieee123"])
    cells = table_line(md, "ieee123", "without", "multi")
    assert cells[3:11] == ["3 (0)", "NC (2.000 ± 1.000)", "NC", "NC (92.00 ± 2.00)", "NC", "NC (100.0)", "120.0",
                           "NC (16.67)"]
    runs[1].metrics["episodes_to_converge"] = 40.0  # one converged seed: the numbers stand
    rows = {("ieee123", "ieee123_unmasked"): table.summarize("ieee123", "ieee123_unmasked", runs)}
    cells = table_line(table.table1_markdown(rows, ["ieee123"]), "ieee123", "without", "multi")
    assert cells[3:5] == ["3 (1)", "2.000 ± 1.000"]


def test_the_csv_holds_every_number_and_the_logged_greedy_baseline(sweep):
    tmp, runs, out, logged = sweep
    rows = list(csv.DictReader((tmp / "report" / "report.csv").open()))
    value = {(r["experiment"], r["seed"], r["quantity"], r["statistic"]): r["value"] for r in rows}
    for run in runs:
        for q in ("restored_weighted", "solution_seconds", "optimality_gap", "train_seconds"):
            assert float(value[(run["experiment"], str(run["seed"]), q, "value")]) == pytest.approx(run[q], rel=1e-12)
    gaps = [r["optimality_gap"] for r in runs if r["experiment"] == "ieee13_masked"]
    assert float(value[("ieee13_masked", "", "optimality_gap", "mean")]) == pytest.approx(statistics.fmean(gaps))
    assert float(value[("ieee13_masked", "", "optimality_gap", "min")]) == pytest.approx(min(gaps))
    assert value[("ieee13_single_masked", "", "status", "missing")] == ""
    assert not [r for r in rows if r["experiment"] == "ieee13_single_masked" and r["statistic"] in ("value", "mean")]
    assert value[("ieee123_unmasked", "", "restored_pct_of_generation", "paper")] == "NC"
    greedy = out["cases"]["ieee13"]["greedy"]  # read from the evaluation run, not recomputed
    (scenario,) = logged["per_scenario"]
    assert greedy["run_id"] == logged["mlflow_run_id"]
    assert greedy["restored_weighted"] == pytest.approx(scenario["restored_weighted"], rel=1e-12)
    assert greedy["gap"] == pytest.approx(logged["mean_gap"], rel=1e-12) and greedy["gap"] == scenario["gap"]
    assert greedy["seconds"] == pytest.approx(logged["solution_seconds_mean"], rel=1e-12)
    assert scenario["optimum_weighted"] == pytest.approx(runs[0]["optimum_weighted"])  # the same case
    assert float(value[("greedy", "", "restored_weighted", "value")]) == pytest.approx(greedy["restored_weighted"])
    md = (tmp / "report" / "report.md").read_text()
    assert f"| ieee13 | 2600 | {runs[0]['optimum_weighted']:.1f} |" in md and f"{100 * greedy['gap']:.2f}" in md
    assert "ieee13: greedy baseline missing" not in md


def test_the_figures_are_real_images(sweep):
    tmp, _, out, _ = sweep
    assert out["figures"] == ["training_ieee13.png", "execution_ieee13.png", "map_ieee13.png"]
    md = (tmp / "report" / "report.md").read_text()
    for name in out["figures"]:
        image = mpimg.imread(tmp / "report" / name)
        assert image.shape[0] > 300 and image.shape[1] > 500, name
        colours = np.unique((image[..., :3] * 255).astype(int).reshape(-1, 3), axis=0)
        assert len(colours) > 50 and image[..., :3].std() > 0.05, name  # lines and fills, not a blank canvas
        assert f"]({name})" in md


@pytest.mark.slow  # a process start; the other stores: the test below
def test_a_store_without_runs_is_one_error_line_on_the_command_line(tmp_path):
    (tmp_path / "empty.db").touch()  # an empty sqlite file: the start-up check gives it MLflow's tables, no runs
    uri = f"sqlite:///{tmp_path}/empty.db"
    proc = subprocess.run([sys.executable, "-m", "marl_restore", "task=report", f"tracking.uri={uri}",
                           f"report.dir={tmp_path}/report", f"hydra.run.dir={tmp_path}/run"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.splitlines() == [proc.stderr.strip()], proc.stderr[-2000:]
    assert proc.stderr.startswith("error: tracking.uri: ") and "holds no FINISHED training or evaluation run" in proc.stderr
    assert not (tmp_path / "report").exists()


def test_a_store_without_runs_absent_or_unreachable_is_refused(tmp_path):
    (tmp_path / "empty.db").touch()
    with pytest.raises(ConfigError, match="^tracking.uri: .*holds no FINISHED training or evaluation run"):
        report_task(compose([f"tracking.uri=sqlite:///{tmp_path}/empty.db", f"report.dir={tmp_path}/report"]))
    assert not (tmp_path / "report").exists()
    with pytest.raises(ConfigError, match="^tracking.uri: no MLflow store at"):  # an absent file is not created
        report_task(compose([f"tracking.uri=sqlite:///{tmp_path}/absent.db", f"report.dir={tmp_path}/r"]))
    assert not (tmp_path / "absent.db").exists()
    with socket.socket() as refused:
        refused.bind(("127.0.0.1", 0))  # bound, not listening: connections are refused
        uri = f"http://127.0.0.1:{refused.getsockname()[1]}"
        with pytest.raises(ConfigError, match=f"^tracking.uri: the MLflow store {uri} does not answer"):
            report_task(compose([f"tracking.uri={uri}", "tracking.timeout=1", f"report.dir={tmp_path}/r"]))
    assert not (tmp_path / "r").exists()


def test_runs_are_grouped_by_config_and_each_seed_counts_once(tmp_path):
    """Runs made directly in a real sqlite store: one name, two configs (lr), seed 0 run twice with one config."""
    from mlflow.tracking import MlflowClient

    from marl_restore.tracking.report import finished_runs

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    experiment = client.create_experiment("ieee13")

    def run(seed, lr, gap, folder):
        r = client.create_run(experiment, run_name="ieee13_masked", tags={"seed": str(seed)})
        client.log_param(r.info.run_id, "agent.lr", lr)
        client.log_param(r.info.run_id, "seed", str(seed))
        client.log_param(r.info.run_id, "tracking.uri", folder)  # paths do not split a group
        client.log_metric(r.info.run_id, "final/optimality_gap", gap)
        client.set_terminated(r.info.run_id, "FINISHED")

    run(0, "0.5", 0.9, "a")  # the oldest config: listed under its hash
    run(0, "0.001", 0.3, "a")
    run(0, "0.001", 0.1, "b")  # the same seed and config again: only this newer one counts
    run(1, "0.001", 0.2, "a")
    runs, superseded = finished_runs(client, ["ieee13"])
    assert superseded == 1
    by_name: dict = {}
    for r in runs:
        by_name.setdefault(r.experiment, []).append(r)
    assert sorted(len(v) for v in by_name.values()) == [1, 2]
    assert sorted(r.metrics["optimality_gap"] for r in by_name["ieee13_masked"]) == [0.1, 0.2]
    (other,) = [name for name in by_name if name != "ieee13_masked"]
    assert other.startswith("ieee13_masked [config ") and by_name[other][0].metrics["optimality_gap"] == 0.9
