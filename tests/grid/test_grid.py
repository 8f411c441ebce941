"""Grid layer against the real OpenDSS engine on the IEEE13 case."""

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from marl_restore.grid import RestorationGrid, load_spec
from marl_restore.grid.scenario import Scenario
from marl_restore.grid.spec import spec_path
from marl_restore.optimum import enumerate_optimum

PAPER_STATE = (0, 1, 1, 0, 0, 0, 1, 0, 1)  # loads 645, 634, 671, 675: the paper's 2563 kW


@pytest.fixture(scope="module")
def grid():
    """The paper's DER model (three-phase kVA only), where its 2563 kW state is feasible."""
    return RestorationGrid("ieee13", der_rating="total")


@pytest.fixture(scope="module")
def per_phase():
    return RestorationGrid("ieee13")


def test_case_matches_the_paper(grid):
    assert grid.microgrid_names == ["mg1", "mg2"]
    assert [len(b) for b in grid.microgrid_breakers] == [4, 5]
    assert grid.available_kw == 2600.0
    assert grid.controllable_kw == pytest.approx(3461.0)


def test_all_open_is_feasible_with_nothing_restored(grid):
    result = grid.evaluate(grid.post_outage_state)
    assert result.feasible and result.converged
    assert result.restored_weighted == 0.0
    assert abs(result.restored_kw) < 1e-3
    assert result.energized_loads == ()


def test_all_closed_is_infeasible_and_names_the_constraint(grid):
    result = grid.evaluate((1,) * 9)
    assert not result.feasible
    assert "der_kw:pv1" in result.violations  # 3461 kW of load on 2600 kW of DERs
    assert sum(result.der_kw) > 2600.0


def test_feasible_state_matches_direct_opendss_readings(grid):
    result = grid.evaluate_fresh(PAPER_STATE)
    assert result.feasible
    assert result.restored_rated_kw == pytest.approx(170 + 400 + 1150 + 843)
    assert result.restored_weighted == pytest.approx(170 + 10 * 400 + 10 * 1150 + 843)  # 634, 671 critical
    dss = grid.dss
    served = 0.0
    for name in grid.load_names:
        dss.Circuit.SetActiveElement(f"load.{name}")
        served += sum(dss.CktElement.Powers()[0::2])
    assert served == pytest.approx(result.restored_kw, abs=1e-3)
    assert dss.Circuit.Losses()[0] / 1000 == pytest.approx(result.losses_kw)
    # Voltages of the energized island read bus by bus.
    mags = []
    for bus in ["632", "671", "675", "634", "680", "cb671_load"]:
        dss.Circuit.SetActiveBus(bus)
        mags += [m for m in dss.Bus.puVmagAngle()[0::2]]
    assert min(mags) >= result.v_min - 1e-9 and max(mags) <= result.v_max + 1e-9
    dss.Circuit.SetActiveBus("cb646_load")  # open breaker: dead
    assert max(dss.Bus.puVmagAngle()[0::2]) < 1e-3
    # Droop-equivalent sharing: every DER at the same fraction of its rating.
    fractions = np.array(result.der_kw) / grid.der_kw_cap
    assert np.ptp(fractions) < 1e-4


def test_one_phase_over_its_rating_is_infeasible_per_phase(grid, per_phase):
    total = grid.evaluate_fresh(PAPER_STATE)
    result = per_phase.evaluate_fresh(PAPER_STATE)
    assert total.feasible and not result.feasible and result.violations == ("der_phase:pv1",)
    # Read straight from OpenDSS: pv1 (the island's reference source) is within its total kVA, but
    # one phase current exceeds its rated current (kVA / 3 at nominal voltage).
    assert math.hypot(result.der_kw[0], result.der_kvar[0]) < 1200.0
    dss = per_phase.dss
    dss.Circuit.SetActiveBus("632")
    rated = 1200.0 / 3 / dss.Bus.kVBase()
    dss.Circuit.SetActiveElement("vsource.pv1_gfm")
    amps = dss.CktElement.CurrentsMagAng()[0:6:2]
    assert max(amps) > 1.25 * rated and min(amps) < rated
    assert result.der_phase_loading[0] == pytest.approx(max(amps) / rated)
    named = per_phase.explain(PAPER_STATE)
    assert {(v["limit"], v["der"]) for v in named} == {("der_phase:pv1", "pv1")}
    assert all(v["value"] > v["limit_value"] for v in named)
    assert per_phase.explain(per_phase.post_outage_state) == []


def test_explain_names_elements_and_sections(grid):
    state = (1,) * 9
    named = grid.explain(state)
    kinds = {v["limit"] for v in named}
    assert set(grid.evaluate(state).violations) == kinds
    for v in named:
        if v["element"] is not None:
            assert v["section"] >= 0 and v["value"] is not None


def test_explain_right_after_a_check_reads_the_same_as_a_fresh_solve(per_phase):
    """explain reuses the solve a check just made (the engine still holds it): the same violations as
    when it solves again (values to solver precision: OpenDSS starts from the last solution), on IEEE13
    states that fail, and after a scenario change it solves anew."""

    def named(state):
        return [({k: v for k, v in d.items() if k != "value"}, d["value"]) for d in per_phase.explain(state)]

    def same(a, b):
        return [x for x, _ in a] == [x for x, _ in b] and all(
            u == pytest.approx(v, rel=1e-6) for (_, u), (_, v) in zip(a, b))

    failing = [s for s in itertools.product((0, 1), repeat=9) if not per_phase.evaluate_fresh(s).feasible][:40]
    assert len(failing) == 40
    for state in failing:
        per_phase.evaluate_fresh(per_phase.post_outage_state)
        fresh = named(state)  # solves: the engine held another state
        per_phase.evaluate_fresh(state)
        assert same(named(state), fresh)
    per_phase.evaluate_fresh(failing[0])
    base = named(failing[0])  # reused
    per_phase.set_scenario(Scenario(load_scale=[1.3] * len(per_phase.load_names)))
    try:
        scaled = named(failing[0])  # not the base demand's solution, though the engine last solved this state
        per_phase.evaluate_fresh(per_phase.post_outage_state)
        assert same(scaled, named(failing[0])) and not same(scaled, base)
    finally:
        per_phase.set_scenario(Scenario())


def test_cache_returns_the_fresh_result(grid):
    grid.cache_clear()
    first = grid.evaluate(PAPER_STATE)
    grid.evaluate((1, 0, 0, 1, 1, 0, 1, 0, 1))
    hits = grid.cache_info().hits
    again = grid.evaluate(list(PAPER_STATE))
    assert again is first and grid.cache_info().hits == hits + 1
    fresh = grid.evaluate_fresh(PAPER_STATE)
    assert fresh.violations == first.violations and fresh.energized_loads == first.energized_loads
    for field in ("restored_kw", "losses_kw", "v_min", "v_max", "max_line_loading"):
        assert getattr(fresh, field) == pytest.approx(getattr(first, field), rel=1e-7)


def test_reset_restores_the_post_outage_state(grid):
    before = RestorationGrid("ieee13").evaluate_fresh(grid.post_outage_state)
    grid.evaluate_fresh((1,) * 9)
    after = grid.reset()
    assert after.state == before.state and after.feasible
    assert after.restored_kw == pytest.approx(before.restored_kw, abs=1e-6)
    assert after.v_min == pytest.approx(before.v_min, abs=1e-9)
    for element in ("line.cb646", "line.cb671"):
        grid.dss.Circuit.SetActiveElement(element)
        assert grid.dss.CktElement.IsOpen(1, 0)


@pytest.mark.parametrize("der_rating, coupling, weighted", [
    ("total", "networked", 16513.0), ("total", "isolated", 16270.0),
    ("per_phase", "networked", 16368.0), ("per_phase", "isolated", 16028.0)])
def test_enumeration_agrees_with_an_independent_check(der_rating, coupling, weighted):
    found = enumerate_optimum(RestorationGrid("ieee13", coupling=coupling, der_rating=der_rating))
    best = found["best"]
    assert best.feasible and best.restored_weighted == pytest.approx(weighted)
    # Independent check: a fresh engine, no cache, every state with more load is infeasible.
    check = RestorationGrid("ieee13", coupling=coupling, der_rating=der_rating, cache_size=0)
    assert check.evaluate(best.state).feasible
    value = dict(zip(check.load_names, check.load_rated_kw * check.load_weight))
    per_breaker = [sum(value[n] for n in loads) for loads in check.breaker_loads]
    for state in itertools.product((0, 1), repeat=9):
        if sum(k for k, s in zip(per_breaker, state) if s) > weighted + 1e-6:
            assert not check.evaluate(state).feasible, state


def critical_breakers(grid: RestorationGrid) -> list[str]:
    """Breakers whose loads weigh above 1, as the engine reads them."""
    weight = dict(zip(grid.load_names, grid.load_weight))
    return [b for b, loads in zip(grid.breaker_names, grid.breaker_loads) if any(weight[n] > 1 for n in loads)]


def test_ieee13_carries_the_documented_critical_set(grid):
    assert critical_breakers(grid) == ["cb634", "cb671"]  # each microgrid's largest three-phase service
    assert set(grid.load_weight) == {1.0, 10.0}
    assert float(grid.load_rated_kw[grid.load_weight > 1].sum()) == pytest.approx(400 + 1150)


def test_weights_change_the_optimum(tmp_path, grid):
    """Only the small load 652 (128 kW, left out of the unweighted total-kVA optimum) is critical: the weighted
    optimum restores it; weights=uniform gives the unweighted answer back."""
    data = yaml.safe_load(spec_path("ieee13").read_text())
    for mg in data["microgrids"]:
        for b in mg["breakers"]:
            b["weight"] = 10 if b["name"] == "cb652" else 1
    path = tmp_path / "ieee13_652.yaml"
    path.write_text(yaml.safe_dump(data))
    weighted = enumerate_optimum(RestorationGrid(load_spec(path), der_rating="total"))["best"]
    uniform = enumerate_optimum(RestorationGrid(load_spec(path), der_rating="total", weights="uniform"))["best"]
    closed = {r: [b for b, s in zip(grid.breaker_names, r.state) if s] for r in (weighted, uniform)}
    assert closed[uniform] == ["cb634", "cb671", "cb692", "cb675"]
    assert uniform.restored_weighted == uniform.restored_rated_kw == pytest.approx(2563.0)
    assert "cb652" in closed[weighted]
    assert weighted.restored_weighted == pytest.approx(weighted.restored_rated_kw + 9 * 128)
    assert weighted.restored_rated_kw < uniform.restored_rated_kw  # priority bought with kW


def test_isolated_mode_splits_the_feeder(grid):
    isolated = RestorationGrid("ieee13", coupling="isolated")
    def island_of(g, der):
        return next(i for i, isl in enumerate(g.islands(g.post_outage_state)) if g.der_section[der] in isl)

    assert island_of(grid, 0) == island_of(grid, 1) == island_of(grid, 2)
    assert island_of(isolated, 0) != island_of(isolated, 1) == island_of(isolated, 2)
    result = isolated.evaluate((0, 0, 0, 0, 0, 0, 1, 0, 0))  # 1150 kW on MG2's own 1600 kW
    assert result.feasible and result.der_kw[0] == pytest.approx(0.0, abs=1e-3)
    assert math.isclose(result.der_kw[1] / 1000, result.der_kw[2] / 600, rel_tol=1e-4)


def test_budget_screen_is_exact(grid):
    screened = 0
    check = RestorationGrid("ieee13", der_rating="total", cache_size=0)
    for state in itertools.product((0, 1), repeat=9):
        truth = check.evaluate(state).feasible
        if grid.over_budget(state):
            screened += 1
            assert not truth, state  # the screen only ever rules out infeasible states
        assert grid.is_feasible(state) == truth
    assert screened > 50  # and it decides a good share of them without a power flow


def test_without_the_budget_screen_every_check_is_a_power_flow():
    states = list(itertools.product((0, 1), repeat=9))
    solves = {}
    for screen in (True, False):
        grid = RestorationGrid("ieee13", budget_screen=screen)
        verdicts = [grid.is_feasible(s) for s in states]
        solves[screen] = grid.solve_cache_info().misses
        assert verdicts == [grid.evaluate(s).feasible for s in states]
        assert grid.within_budget((1,) * 9) is not screen  # 3461 kW of load on 2600 kW of DERs
    assert solves[False] > solves[True]


def test_building_a_grid_keeps_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # OpenDSS moves the process cwd on a new context and on compile
    RestorationGrid("ieee13")
    assert Path.cwd() == tmp_path
