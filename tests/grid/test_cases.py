"""IEEE123 and IEEE8500 networked-microgrid cases: specs, partition tool, both coupling modes, maps."""

import dataclasses

import numpy as np
import pytest
import yaml

from marl_restore.grid import RestorationGrid, SpecError, load_spec, parse_spec
from marl_restore.cases.partition import build
from marl_restore.cases.render import render
from marl_restore.grid.scenario import Scenario, ScenarioSampler, draw_scenario
from marl_restore.grid.spec import spec_path
from marl_restore.viz.maps import draw_feeder_map

PAPER = {  # Vu et al., Sec. III-B/C: microgrids, breakers per microgrid, DER kW, controllable kW
    "ieee123": {"breakers": [10, 5, 3, 3, 5], "der_kw": 2400.0, "controllable_kw": 3025.0},
    "ieee8500": {"n_microgrids": 10, "n_breakers": 77, "der_kw": 2400.0, "controllable_kw": 4090.0},
}


# Each microgrid's critical section (weight 10): the one holding its largest three-phase service;
# IEEE8500 has none (split-phase service transformers only): each microgrid's largest section.
CRITICAL = {
    "ieee123": (["cb_l67", "cb_l47", "cb_l64"], 595.0),  # services at 76, 48, 65; mg3, mg4 have none
    "ieee8500": (["cb_ln81354564-8", "cb_ln6991377-17", "cb_ln6268990-3", "cb_ln5772710-2", "cb_ln5746548-1",
                  "cb_ln5803300-1", "cb_ln5501004-1", "cb_ln5502530-1", "cb_ln5804798-3", "cb_ln6375549-6"], 759.29),
}


@pytest.fixture(scope="module", params=["ieee123", "ieee8500"])
def name(request):
    return request.param


@pytest.fixture(scope="module")
def grids(name, shared_grid):
    return {c: shared_grid(name, coupling=c) for c in ("networked", "isolated")}


def test_spec_sizes_match_the_paper(name, grids):
    spec, grid, paper = load_spec(name), grids["networked"], PAPER[name]
    sizes = [len(mg.breakers) for mg in spec.microgrids]
    if "breakers" in paper:
        assert sizes == paper["breakers"]
    else:
        assert len(sizes) == paper["n_microgrids"] and sum(sizes) == paper["n_breakers"]
    assert sum(d.kw for d in spec.ders) == grid.available_kw == paper["der_kw"]
    assert all(d.mode == "grid_forming" and d.phases == 3 for d in spec.ders)
    assert [len(mg.ders) for mg in spec.microgrids] == [1] * len(spec.microgrids)
    assert grid.controllable_kw == pytest.approx(paper["controllable_kw"], rel=0.05)
    # every breaker switches load, and no load sits behind two breakers
    assert all(grid.breaker_loads) and len(set(grid.load_names)) == len(grid.load_names)


@pytest.fixture(scope="module")
def case(name):
    """What the partition tool builds (it compiles the raw feeder): once per feeder."""
    return build(name)


def test_committed_spec_is_what_the_partition_tool_writes(name, case):
    assert spec_path(name).read_text() == render(case)


def test_committed_case_carries_the_documented_critical_set(name, grids):
    grid, (breakers, critical_kw) = grids["networked"], CRITICAL[name]
    weight = dict(zip(grid.load_names, grid.load_weight))
    per_breaker = [{weight[n] for n in loads} for loads in grid.breaker_loads]
    assert [b for b, w in zip(grid.breaker_names, per_breaker) if w == {10.0}] == breakers
    assert all(w == {1.0} for b, w in zip(grid.breaker_names, per_breaker) if b not in breakers)
    assert float(grid.load_rated_kw[grid.load_weight > 1].sum()) == pytest.approx(critical_kw)
    assert 0.1 < critical_kw / grid.controllable_kw < 0.3
    assert {b.weight for b in load_spec(name).with_weights("uniform").breakers} == {1.0}


def test_partition_keeps_ties_on_cores_and_ders_sized_to_load(case, grids):
    for mg in case.microgrids:
        assert mg.der_bus in mg.core and mg.breakers
        for tie in mg.ties:  # a tie's ends on this side are in the core
            u, v = case.topo.edge_of(tie)
            assert {u, v} & mg.buses <= mg.core
    # Each unit carries its core alone (isolated, every breaker open) with the plan's headroom ...
    alone = grids["isolated"].reset()
    assert alone.feasible
    assert max(alone.der_phase_loading) <= 1 / case.plan.core_headroom + 1e-6
    assert all(kw <= mg.der_kw / case.plan.core_headroom + 1e-6 for kw, mg in zip(alone.der_kw, case.microgrids))
    # ... and the kW beyond that floor follow controllable load (one der_step_kw of rounding).
    floors = np.array([max(kw, loading * mg.der_kw) * case.plan.core_headroom
                       for kw, loading, mg in zip(alone.der_kw, alone.der_phase_loading, case.microgrids)])
    spare = np.array([mg.der_kw for mg in case.microgrids]) - floors
    ctrl = np.array([mg.controllable_kw for mg in case.microgrids])
    assert np.abs(spare - spare.sum() * ctrl / ctrl.sum()).max() < 2 * case.plan.der_step_kw


def test_coupling_modes_fix_the_islands(name, grids):
    for coupling, grid in grids.items():
        islands = [isl for isl in grid.islands(grid.post_outage_state) if set(grid.der_section) & isl]
        with_ders = [set(grid.der_section) & isl for isl in islands]
        if coupling == "networked":  # every tie closed: one island, one shared budget
            assert len(islands) == 1
        else:  # every microgrid alone on its own DER
            assert len(islands) == len(grid.der_names) and all(len(d) == 1 for d in with_ders)


def test_post_outage_and_overload_in_both_modes(name, grids):
    for grid in grids.values():
        off = grid.evaluate(grid.post_outage_state)  # only the microgrid cores are on
        core = set(np.asarray(grid.load_names)[grid.load_always_on])
        assert off.feasible and set(off.energized_loads) == core
        assert off.restored_rated_kw == pytest.approx(grid.always_on_kw) and grid.always_on_kw > 0
        assert 0.97 < off.v_min <= off.v_max < 1.03
        on = grid.evaluate((1,) * len(grid.breaker_names))  # more load than DER: capacity trips
        assert on.converged and not on.feasible
        assert any(v.startswith("der_kw:") for v in on.violations)
        assert on.restored_rated_kw == pytest.approx(grid.controllable_kw + grid.always_on_kw)


def test_core_loads_are_served_and_counted(shared_grid):
    grid = shared_grid("ieee123")
    result = grid.evaluate_fresh(grid.post_outage_state)
    core = {"s52a", "s53a", "s60a"}  # the mg5 core, behind no breaker (100 kW)
    assert set(np.asarray(grid.load_names)[grid.load_always_on]) == core
    assert grid.always_on_kw == pytest.approx(100.0) and result.restored_rated_kw == pytest.approx(100.0)
    served = 0.0
    for name in core:  # read from OpenDSS: each draws its rated power
        grid.dss.Circuit.SetActiveElement(f"load.{name}")
        served += sum(grid.dss.CktElement.Powers()[0::2])
    assert served == pytest.approx(100.0, rel=1e-6)
    assert sum(result.der_kw) == pytest.approx(100.0 + result.losses_kw, rel=1e-6)
    assert not grid.over_budget(grid.post_outage_state)


def test_one_breaker_energizes_exactly_its_section(name, grids):
    grid = grids["isolated"]
    spec = load_spec(name)
    # the first breaker of the first microgrid: a lateral head off the core
    state = [0] * len(grid.breaker_names)
    state[grid.microgrid_breakers[0][0]] = 1
    result = grid.evaluate(state)
    added = set(result.energized_loads) - set(grid.evaluate(grid.post_outage_state).energized_loads)
    assert added == set(grid.breaker_loads[grid.microgrid_breakers[0][0]])
    assert result.feasible and result.restored_weighted > 0
    assert spec.breakers[0].line  # line breakers: loads come from the section behind the line


def test_breakers_behind_open_ones_share_the_solve(name, grids):
    """Closing a breaker whose sections stay dead changes no power flow: one solve serves both
    states, and the shared result equals a fresh solve of the state as given."""
    grid = grids["networked"]
    rng = np.random.default_rng(0)
    n = len(grid.breaker_names)
    pairs = []
    for _ in range(400):
        state = tuple(int(x) for x in rng.random(n) < 0.3)
        if grid.canonical(state) != state:
            pairs.append(state)
        if len(pairs) == 3:
            break
    assert pairs, "every sampled state has all its closed breakers energized"
    for state in pairs:
        grid.cache_clear()
        shared = grid.evaluate(grid.canonical(state))
        result = grid.evaluate(state)
        assert grid.solve_cache_info().misses == 1 and result.state == state
        fresh = grid.evaluate_fresh(state)
        assert (fresh.feasible, fresh.violations, fresh.energized_loads) == (
            result.feasible, result.violations, result.energized_loads) == (
            shared.feasible, shared.violations, shared.energized_loads)
        for field in ("restored_kw", "losses_kw", "v_min", "v_max", "max_line_loading"):
            assert getattr(fresh, field) == pytest.approx(getattr(result, field), rel=1e-6, abs=1e-6)


def test_a_fresh_check_reuses_the_solve_only_for_dead_switches(name, grids):
    """Execution's fresh checks: closing a breaker between dead sections keeps the state's power flow,
    so the check reuses the solve of the state being left (the same numbers, no new solve); a close
    with an energized end is solved afresh."""
    grid = grids["networked"]
    rng = np.random.default_rng(1)
    n, tried = len(grid.breaker_names), 0
    for _ in range(200):
        state = tuple(int(x) for x in rng.random(n) < 0.2)
        since = grid.evaluate_fresh(state)
        live = grid.energized_sections(state)
        dead = [b for b in range(n) if not state[b] and not set(grid.breaker_sections[b]) & live]
        touching = [b for b in range(n) if not state[b] and set(grid.breaker_sections[b]) & live]
        if not since.feasible or not dead or not touching:
            continue
        for b, reused in ((dead[0], True), (touching[0], False)):
            after = state[:b] + (1,) + state[b + 1:]
            solves = grid._last_solve
            checked = grid.evaluate_fresh(after, since)
            assert checked.state == after and (grid._last_solve is solves) == reused
            fresh = grid.evaluate_fresh(after)
            assert (checked.feasible, checked.violations, checked.energized_loads) == (
                fresh.feasible, fresh.violations, fresh.energized_loads)
            assert checked.restored_kw == pytest.approx(fresh.restored_kw, rel=1e-6, abs=1e-6)
            if reused:
                assert checked.restored_kw == since.restored_kw and checked.energized_loads == since.energized_loads
        tried += 1
        if tried == 3:
            break
    assert tried, "no sampled feasible state has both a dead and a live open breaker"


def test_regulators_neutral_and_capacitors_as_specified(name, grids):
    grid, spec = grids["networked"], load_spec(name)
    dss = grid.dss
    assert spec.controls.regulator_taps == "neutral"
    for reg in dss.RegControls.AllNames():
        dss.RegControls.Name(reg)
        dss.Transformers.Name(dss.RegControls.Transformer())
        dss.Transformers.Wdg(dss.RegControls.Winding())
        assert dss.Transformers.Tap() == 1.0
    states = []
    for cap in dss.Capacitors.AllNames():
        dss.Capacitors.Name(cap)
        states += dss.Capacitors.States()
    assert states and all(s == (0 if spec.controls.capacitors == "open" else 1) for s in states)


def test_map_marks_microgrids_and_energized_part(name, grids, tmp_path):
    grid = grids["networked"]
    state = [0] * len(grid.breaker_names)
    state[0] = 1
    path = draw_feeder_map(grid, state, tmp_path / "map.png")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and 20_000 < len(data) < 300_000
    assert len(grid.bus_coords) > 0.9 * len(grid.graph)  # coordinates from the feeder files


def test_controls_and_coords_keys_are_validated():
    data = yaml.safe_load(spec_path("ieee123").read_text())
    with pytest.raises(SpecError, match="controls.regulator_taps"):
        parse_spec({**data, "controls": {"regulator_taps": "boost"}}, source="x.yaml")
    with pytest.raises(SpecError, match="controls: unknown key 'taps'"):
        parse_spec({**data, "controls": {"taps": "neutral"}}, source="x.yaml")
    with pytest.raises(SpecError, match="bus_coords"):
        parse_spec({**data, "bus_coords": 3}, source="x.yaml")
    missing = dataclasses.replace(load_spec("ieee123"), bus_coords="123Bus/nope.dat")
    with pytest.raises(SpecError, match="bus_coords: file not found"):
        RestorationGrid(missing)


def test_batched_close_screen_equals_the_screen_per_flip(name, grids):
    """flips_within_budget (the closes in one pass) gives within_budget of every single flip, bit for bit,
    on random states of random scenarios with breakers out of service and faulted sections."""
    grid, rng = grids["networked"], np.random.default_rng(0)
    sampler = ScenarioSampler(der_available=(0.5, 1.0), load_scale=(0.8, 1.2), stuck_open=0.1, faulted=0.05, split="test")
    n, tight = len(grid.breaker_names), 0
    try:
        for index in range(6):
            draw_scenario(grid, sampler, index)
            for p in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8):
                state = tuple(int(x) for x in rng.random(n) < p)
                per_flip = [grid.within_budget(state[:b] + (1 - s,) + state[b + 1:]) for b, s in enumerate(state)]
                assert grid.flips_within_budget(state).tolist() == per_flip
                tight += not all(per_flip)
    finally:
        grid.set_scenario(Scenario())
    assert tight  # some flips were screened out: the comparison could fail
