"""The MLflow UI in a real headless browser (Debian's chromium, driven by selenium) over a real `mlflow
server` on the loopback: one short IEEE13 training run and three evaluations of it and a baseline on the
same test scenarios. The gaps view task=ui_links prints lists every run by name with its mean gap in
percent; the logged model's page lists the learned evaluations; the compare page names all three.
Screenshots go to the test's tmp_path (``MARL_RESTORE_UI_SHOTS``: that folder instead)."""

import os
import shutil
import time
from pathlib import Path

import pytest

CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")
pytestmark = [pytest.mark.slow, pytest.mark.skipif(
    not (CHROMIUM and DRIVER), reason="needs Debian's chromium and chromium-driver (apt-get install chromium "
                                      "chromium-driver)")]


@pytest.fixture(scope="module")
def store(tmp_path_factory, marl_cli):
    """The store: `python -m marl_restore` trains, then evaluates the run, the run taking turns with the
    completion, and greedy_local, each on the same three test scenarios."""
    from marl_restore.config import compose
    from marl_restore.tasks.evaluate import evaluate_task

    folder = tmp_path_factory.mktemp("ui")
    proc = marl_cli(folder, "+experiment=ieee13_scenarios", "env.communication=none", "agent.algorithm=iql", "train.refusals=true", "train.episodes=12", "train.eval_every=6",
                    "train.validation_scenarios=2", "train.solution_repeats=1", "train.demonstrations=5", run="train")
    assert proc.returncode == 0, proc.stderr[-3000:]
    uri, evaluations = f"sqlite:///{folder}/mlflow.db", {}
    cwd = os.getcwd()
    turns = ["execution.turns=true", "execution.fill=greedy_local_priority", "env.observation=local"]
    for name, extra in (("learned", []), ("turns", turns), ("baseline", [])):
        (folder / name).mkdir()
        os.chdir(folder / name)
        try:
            policy = "greedy_local" if name == "baseline" else str(folder / "train")
            evaluations[name] = evaluate_task(compose(["scenario=random", f"policy={policy}", "scenarios.count=3",
                                                       f"tracking.uri={uri}", *extra]))
        finally:
            os.chdir(cwd)
    return folder, uri, evaluations


@pytest.fixture(scope="module")
def server(store):
    """`mlflow server` over the store (test_mlflow_server's, whose backend is <folder>/server.db)."""
    from test_mlflow_server import Server

    folder = store[0]
    (folder / "server.db").symlink_to(folder / "mlflow.db")
    server = Server(folder)
    server.start()
    yield server.url
    server.stop()


@pytest.fixture(scope="module")
def browser():
    webdriver = pytest.importorskip("selenium.webdriver", reason="needs selenium (pip install -e '.[dev]')")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1900,1000"):
        options.add_argument(flag)
    options.binary_location = CHROMIUM
    driver = webdriver.Chrome(service=Service(DRIVER), options=options)
    yield driver
    driver.quit()


def page_text(browser, url: str, wanted: list[str], shot: Path, seconds: float = 90) -> str:
    """The page's text once it shows every wanted string (or the deadline passes); a screenshot of it."""
    from selenium.webdriver.common.by import By

    browser.get(url)
    deadline = time.monotonic() + seconds
    while True:
        time.sleep(1)
        text = browser.find_element(By.TAG_NAME, "body").text
        if all(w in text for w in wanted) or time.monotonic() > deadline:
            break
    shot.parent.mkdir(parents=True, exist_ok=True)
    browser.save_screenshot(str(shot))
    return text


def test_the_gaps_view_lists_each_evaluation_by_name_with_its_mean_gap_in_percent(store, server, browser, tmp_path):
    from marl_restore.config import compose
    from marl_restore.tasks.ui_links import ui_links_task

    folder, uri, evaluations = store
    shots = Path(os.environ.get("MARL_RESTORE_UI_SHOTS") or tmp_path)
    (links,) = ui_links_task(compose(["task=ui_links", f"tracking.uri={uri}", f"ui.url={server}"]))["experiments"]
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    rows = {e["run_name"]: f"{client.get_run(e['mlflow_run_id']).data.metrics['mean_gap_pct']:g}"
            for e in evaluations.values()}
    assert set(rows) == {"ieee13_scenarios s0", "ieee13_scenarios s0 · turns · fill priority", "greedy_local"}
    text = page_text(browser, links["gaps"], [*rows, "mean_gap_pct", *rows.values()], shots / "gaps_view.png")
    assert "mean_gap_pct" in text and "ieee13-test-s0-n3" in text  # the column and the scenario set
    lines = text.splitlines()
    names = [line for line in lines if line in rows]
    assert sorted(names) == sorted(rows), names  # every evaluation by its name, none nested out of sight
    assert names == sorted(rows, key=lambda n: float(rows[n]))  # best mean gap first
    assert all(value in lines for value in rows.values())  # each one's mean gap in percent

    model = client.get_run(evaluations["learned"]["trained_run_id"]).outputs.model_outputs[0].model_id
    text = page_text(browser, f"{server}/#/experiments/{links['experiment_id']}/models/{model}",
                     ["mean_gap_pct", "ieee13_scenarios s0 · turns · fill priority"], shots / "model_page.png")
    assert "dqn_policy" in text and "ieee13_scenarios s0 · turns · fill priority" in text and "greedy_local" not in text

    (compare,) = links["compare"]
    text = page_text(browser, compare["link"], list(rows), shots / "compare_page.png")
    assert all(name in text for name in rows) and "Comparing 3 Runs" in text
