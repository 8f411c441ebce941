"""task=report's standings on the held-out test split, from a real sqlite store holding two real
task=evaluate runs on IEEE13 (greedy and greedy_multi, 3 test scenarios): each row as the run logged
it, one table per scenario set, learned rows beside their set's optimum and baselines, README's block."""

import json
import shutil
import statistics
from collections import Counter

import pytest
from mlflow.tracking import MlflowClient

from marl_restore.config import compose
from marl_restore.errors import ConfigError
from marl_restore.tasks.evaluate import evaluate_task
from marl_restore.tasks.report import report_task
from marl_restore.tracking.standings import BEGIN, END

POLICIES = ("greedy", "greedy_multi")
HEADER = "| Policy | Scenarios | Mean gap (%) |"


@pytest.fixture(scope="module")
def store(tmp_path_factory, marl_cli):
    """greedy from the command line (it creates the store), greedy_multi in this process (one start-up less)."""
    tmp = tmp_path_factory.mktemp("standings")
    args = ["task=evaluate", "feeder=ieee13", "scenario=random", "scenarios.split=test", "scenarios.count=3"]
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MARL_RESTORE_CACHE", str(tmp / "cache"))  # one optimum cache of its own, empty at first
        proc = marl_cli(tmp, *args, "policy=greedy", run="run_greedy")
        assert proc.returncode == 0, proc.stderr[-3000:]
        results = {"greedy": json.loads((tmp / "run_greedy" / "results.json").read_text())}
        (tmp / "run_greedy_multi").mkdir()
        mp.chdir(tmp / "run_greedy_multi")  # the run folder outside Hydra
        results["greedy_multi"] = evaluate_task(compose([*args, "policy=greedy_multi",
                                                         f"tracking.uri=sqlite:///{tmp}/mlflow.db"]))
    return tmp, results


def tables(md: str) -> dict[str, dict[str, list[str]]]:
    """{scenario set label: {policy: cells}} of a standings.md."""
    out, label, lines = {}, None, md.splitlines()
    for i, line in enumerate(lines):
        if line.startswith(HEADER):
            label = lines[i - 2].rstrip(":")
            out[label] = {}
        elif label and line.startswith("| ") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            out[label][cells[0]] = cells[1:]
        elif not line.strip():
            label = None
    return out


def copy_store(tmp, name):
    folder = tmp / name
    folder.mkdir()
    shutil.copy(tmp / "mlflow.db", folder / "mlflow.db")
    return folder, f"sqlite:///{folder}/mlflow.db"


def test_each_row_is_what_its_evaluation_run_logged(store):
    tmp, results = store
    out = report_task(compose([f"tracking.uri=sqlite:///{tmp}/mlflow.db", "report.feeders=[ieee13]",
                               f"report.dir={tmp}/report"]))
    md = (tmp / "report" / "standings.md").read_text()
    assert out["standings_file"] == str(tmp / "report" / "standings.md") and "readme_file" not in out
    ((label, rows),) = tables(md).items()  # one scenario set: the same feeder, split, seed and count
    assert label == "random scenarios, test split, seed 0, 3 scenarios"
    assert list(rows) == ["optimum", *POLICIES]
    statuses = Counter(s["optimum_status"] for s in results["greedy"]["per_scenario"])
    for policy in POLICIES:
        r = results[policy]
        assert rows[policy][:7] == ["3", f"{100 * r['mean_gap']:.2f}", f"{100 * r['p95_gap']:.2f}",
                                    f"{100 * r['rejected_share']:.2f}", str(r["violations"]),
                                    f"{statuses['optimal']} / {statuses['bounded']}",
                                    f"{r['decision_seconds_mean']:.3f}"]
        assert rows[policy][7] == f"`{r['mlflow_run_id'][:8]}`"
    assert rows["optimum"][:3] == ["3", "0.00", "0.00"] and rows["optimum"][5] == f"{statuses['optimal']} / 0"
    fresh = [s["optimum_seconds"] for r in results.values() for s in r["per_scenario"] if not s["optimum_cached"]]
    # greedy_multi read the cache; the table's mean is of the runs' logged (rounded) seconds
    assert len(fresh) == 3 and float(rows["optimum"][6]) == pytest.approx(statistics.fmean(fresh), abs=1.5e-3)
    # no training run in the store: Table I is missing, not an error
    report = (tmp / "report" / "report.md").read_text()
    assert "missing (`ieee13_masked`)" in report and len(out["missing"]) == 4


def test_learned_rows_sit_beside_their_sets_optimum_and_baselines(store):
    tmp, results = store
    folder, uri = copy_store(tmp, "learned")
    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name("ieee13").experiment_id
    trained = client.create_run(experiment, run_name="ieee13_masked", tags={"seed": "3"})
    client.set_terminated(trained.info.run_id, "FINISHED")
    greedy = client.get_run(results["greedy"]["mlflow_run_id"])

    def evaluation(scenario_seed, gap, policy_kind="learned", policy="runs:/x", execution=None):
        params = {**greedy.data.params, "scenarios.seed": str(scenario_seed), "policy": policy}
        tags = {"task": "evaluate", "policy_kind": policy_kind, "split": "test", "status": "complete"}
        if policy_kind == "learned":
            tags["trained_run_id"] = trained.info.run_id
        if execution:
            tags["execution"] = execution
        run = client.create_run(experiment, run_name="evaluate", tags=tags)
        for k, v in params.items():
            client.log_param(run.info.run_id, k, v)
        for k, v in {"mean_gap": gap, "p95_gap": gap, "rejected_share": 0.0, "violations": 0, "scenarios": 3,
                     "decision_seconds_mean": 0.01}.items():
            client.log_metric(run.info.run_id, f"evaluate/{k}", v)
        client.set_terminated(run.info.run_id, "FINISHED")

    evaluation(0, 0.05)  # the greedy runs' scenario set
    evaluation(7, 0.2)  # another set: no baseline there
    evaluation(7, 0.1)  # the same policy and set again: the newer counts
    evaluation(0, 0.5, "greedy", "greedy")  # a newer greedy on set 0 replaces the real one
    evaluation(0, 0.03, execution="turns")  # the same weights in another execution recipe: another row
    out = report_task(compose([f"tracking.uri={uri}", "report.feeders=[ieee13]", f"report.dir={folder}/report"]))
    sets = tables((folder / "report" / "standings.md").read_text())
    same, other = sets["random scenarios, test split, seed 0, 3 scenarios"], sets[
        "random scenarios, test split, seed 7, 3 scenarios"]
    assert list(same) == ["optimum", "greedy", "greedy_multi", "learned ieee13_masked seed 3",
                          "learned ieee13_masked seed 3, execution=turns"]
    assert same["learned ieee13_masked seed 3, execution=turns"][1] == "3.00"
    assert same["learned ieee13_masked seed 3"][1] == "5.00" and same["greedy"][1] == "50.00"
    assert same["greedy_multi"][1] == f"{100 * results['greedy_multi']['mean_gap']:.2f}"
    assert list(other) == ["optimum", "greedy", "greedy_multi", "learned ieee13_masked seed 3"]
    assert other["greedy"] == ["missing"] * 8 and other["learned ieee13_masked seed 3"][1] == "10.00"
    assert other["learned ieee13_masked seed 3"][5] == "missing"  # it logged no scenarios.csv
    assert other["optimum"][5:7] == ["missing", "missing"]  # neither did any run of its set
    assert [len(s["rows"]) for s in out["standings"]] == [5, 4]
    # the Table I run's case: no task=evaluate scenario=fixed run in the store, so its baseline is missing
    assert out["cases"]["ieee13"]["greedy"] is None
    report = (folder / "report" / "report.md").read_text()
    assert "ieee13: greedy baseline missing" in report and "| missing | missing | missing | missing |" in report


def test_readme_block_is_rewritten_between_its_markers(store, tmp_path, monkeypatch):
    tmp, results = store
    monkeypatch.chdir(tmp_path)
    uri = f"sqlite:///{tmp}/mlflow.db"
    (tmp_path / "README.md").write_text("# Title\n\nno markers here\n")
    overrides = [f"tracking.uri={uri}", "report.feeders=[ieee13]", f"report.dir={tmp_path}/report", "report.readme=true"]
    with pytest.raises(ConfigError, match="^report.readme: README.md needs one line"):
        report_task(compose(overrides))
    assert not (tmp_path / "report").exists()  # checked before any work
    with pytest.raises(ConfigError, match="^report.readme: copies the standings table"):
        compose(overrides + ["report.standings=false"])
    (tmp_path / "README.md").write_text(f"# Title\n\n{BEGIN}\nold table\n{END}\n\nAfter.\n")
    report_task(compose(overrides))
    text = (tmp_path / "README.md").read_text()
    head, block = text.split(BEGIN + "\n")
    block, tail = block.split(END)
    assert head == "# Title\n\n" and tail == "\n\nAfter.\n" and "old table" not in block
    lines = [line for line in block.strip().splitlines() if line.startswith("|")]
    assert lines[0] == "| Feeder | Policy | Mean gap (%) | p95 gap (%) | Refused (%) |"
    assert "docs/results/standings.md" in block
    r = results["greedy"]
    assert f"| ieee13 | greedy | {100 * r['mean_gap']:.2f} | {100 * r['p95_gap']:.2f} | " \
           f"{100 * r['rejected_share']:.2f} |" in lines
    assert lines[2] == "| ieee13 | optimum | 0.00 | 0.00 |  |" and len(lines) == 5
    report_task(compose(overrides))
    assert (tmp_path / "README.md").read_text() == text  # the same store: the same block
