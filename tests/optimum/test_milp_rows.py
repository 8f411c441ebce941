"""The MILP's rows against OpenDSS where the limits bind: every feasible state that no further close
keeps feasible passes the rows, and most states one section beyond fail them."""

import numpy as np
import pytest

from marl_restore.grid import RestorationGrid
from marl_restore.grid.scenario import ScenarioSampler, draw_scenario
from marl_restore.optimum.milp import read_network, solve_milp
from marl_restore.optimum.milp.model import IslandModel


def maximal_states(grid, rng, count):
    """(feasible state, a state one section beyond it) pairs: closes in a random order, each kept while
    the state stays feasible, so every single further close fails."""
    for _ in range(count):
        state = list(grid.post_outage_state)
        order = rng.permutation([b for b in range(len(state)) if b not in grid.forbidden])
        for b in order:
            if grid.is_feasible(state[:b] + [1] + state[b + 1:]):
                state[b] = 1
        beyond = next((state[:b] + [1] + state[b + 1:] for b in order if not state[b]
                       and grid.energized_sections(state[:b] + [1] + state[b + 1:]) != grid.energized_sections(state)), None)
        yield state, beyond


@pytest.mark.parametrize("feeder,walks", [("ieee13", 8), ("ieee123", 8),
                                          pytest.param("ieee8500", 4, marks=pytest.mark.slow)])  # IEEE8500: a minute
def test_rows_admit_every_maximal_feasible_state_and_reject_most_beyond(feeder, walks, shared_grid):
    grid = shared_grid(feeder, coupling="networked")
    sampler = ScenarioSampler(der_available=(0.5, 1.0), load_scale=(0.8, 1.2), split="test")
    net = read_network(grid)
    rng = np.random.default_rng(0)
    admitted, beyond, rejected = 0, 0, 0
    for index in (0, 1, 2):
        grid.set_scenario(draw_scenario(grid, sampler, index))
        net.refresh()
        models = [IslandModel(net, k, net.scenario(), 1e-4) for k in range(len(net.islands))]
        for state, over in maximal_states(grid, rng, walks):
            on = grid.energized_sections(state)
            for model in models:
                assert model.admits(on & set(model.island.sections)), (feeder, index, state)
                admitted += 1
            if over is not None:
                more = grid.energized_sections(over)
                passes = all(m.admits(more & set(m.island.sections)) for m in models)
                assert passes or not grid.is_feasible(over), (feeder, index, over)  # a phase current can fall
                beyond += 1
                rejected += not passes
    assert admitted >= 3 * walks and beyond >= 2 * walks and rejected >= 0.5 * beyond, (admitted, beyond, rejected)


@pytest.mark.slow  # two IEEE123 networked MILP proofs
def test_an_answer_the_rows_cut_off_is_never_called_optimal():
    """A row that is no relaxation (here a breaker-tree row made to forbid a section of the proven
    optimum) can end a proof early; the feasible answer it cuts off (the warm start offers it) then
    makes the status ``bounded``, with ``rows_consistent`` false."""
    grid = RestorationGrid("ieee123", coupling="networked")
    found = solve_milp(grid)
    assert found["status"] == "optimal" and found["rows_consistent"]
    on = grid.energized_sections(found["best"].state)
    wrong_rows = 0
    for model in found["models"]:
        for s, row in model.tree_rows.items():
            if s in on:  # e_s - e_parent <= -1: s off in every state the model admits
                model.h.changeRowBounds(row, -np.inf, -1.0)
                wrong_rows += 1
    assert wrong_rows
    wrong = solve_milp(grid, net=found["network"], models=found["models"], start=found["best"].state)
    assert wrong["best"].restored_weighted == pytest.approx(found["best"].restored_weighted)
    assert not wrong["rows_consistent"] and wrong["status"] == "bounded"
