"""Speed-only changes leave results unchanged: the caches and the fast island bookkeeping."""

import json

import networkx as nx
import numpy as np
import pytest


@pytest.mark.parametrize("name", ["ieee123", "ieee8500"])
def test_budget_screen_matches_an_independent_island_count(name, shared_grid):
    grid = shared_grid(name, coupling="networked")
    rng = np.random.default_rng(2)
    tol = 1.0 + grid.spec.limits.der_tolerance
    outcomes = set()
    for p in (0.2, 0.5, 0.8, 1.0):
        for _ in range(40):
            state = tuple(int(x) for x in rng.random(len(grid.breaker_names)) < p)
            graph = nx.Graph()  # an independent island count: sections joined by closed breakers and ties
            graph.add_nodes_from(range(grid.n_sections))
            graph.add_edges_from([e for e, s in zip(grid.breaker_sections, state) if s] + grid.tie_sections)
            islands = list(nx.connected_components(graph))
            assert sorted(map(sorted, islands)) == sorted(map(sorted, grid.islands(state)))
            expected = False
            for island in islands:
                ders = [i for i, s in enumerate(grid.der_section) if s in island]
                if any(grid.der_grid_forming[i] for i in ders):
                    load = grid.load_rated_kw[np.isin(grid.load_section, list(island))].sum()
                    expected |= bool(load > grid.der_kw_cap[ders].sum() * tol)
            assert grid.over_budget(state) == expected, state
            outcomes.add(expected)
    assert outcomes == {False, True}


def _train(marl_cli, tmp_path, tag, *overrides):
    """The pinned run's configuration (conftest's pinned_run) with ``overrides``: its results."""
    proc = marl_cli(tmp_path, "+experiment=ieee13_masked", "train.episodes=20", "seed=5", *overrides, run=tag)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((tmp_path / tag / "results.json").read_text())


@pytest.mark.slow  # a second training
def test_training_is_the_same_without_any_cache(tmp_path, pinned_run, marl_cli):
    cached = json.loads((pinned_run / "results.json").read_text())
    uncached = _train(marl_cli, tmp_path, "uncached", "feeder.cache_size=0")
    for key in ("restored_weighted", "optimality_gap", "violations_train", "selected_episode",
                "final_policy_value", "closed_breakers", "frames"):
        assert cached[key] == uncached[key], key
    assert [s["actions"] for s in cached["sequence"]] == [s["actions"] for s in uncached["sequence"]]
    # Pinned end to end (seed 5, 20 episodes, per agent): a refactoring that changes what a seed gives fails here.
    assert (cached["restored_weighted"], cached["closed_breakers"], cached["frames"]) == (
        15670.0, ["cb645", "cb634", "cb671"], 200)


@pytest.mark.slow  # one more training
def test_a_degenerate_random_scenario_is_the_fixed_case(tmp_path, pinned_run, marl_cli):
    """scenario=random with every range collapsed onto the spec's values draws the base case at every
    reset: the run must equal scenario=fixed bit for bit (the scenario machinery is neutral)."""
    fixed = json.loads((pinned_run / "results.json").read_text())  # ieee13_masked: scenario=fixed
    neutral = _train(marl_cli, tmp_path, "neutral", "scenario=random", "scenario.der_available=[1,1]",
                     "scenario.load_scale=[1,1]", "scenario.priority_probability=0", "scenario.stuck_open=0",
                     "scenario.faulted=0", "train.validation_scenarios=1")
    for key in ("restored_weighted", "violations_train", "closed_breakers", "frames"):
        assert fixed[key] == neutral[key], key
    assert [s["actions"] for s in fixed["sequence"]] == [s["actions"] for s in neutral["sequence"]]
