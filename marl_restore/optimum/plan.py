"""The per-scenario optimum as an operator's switching plan (``policy=milp``, ``train.teacher=milp``)."""

from __future__ import annotations

import time

from ..config import Config
from ..grid import RestorationGrid
from ..policies import execute_plan
from . import optimum_from_config


def milp_plan(cfg: Config, grid: RestorationGrid) -> dict:
    """The scenario's optimum, executed breaker by breaker: a dead section's breakers close first, then
    the head that energizes it, heads in an order that keeps every switched-to state feasible."""
    start = time.perf_counter()
    target = tuple(optimum_from_config(grid, cfg)["optimum_state"])
    energized = grid.energized_sections(grid.post_outage_state)
    heads = [b for b, (near, _) in enumerate(grid.breaker_sections) if target[b] and near in energized]
    states, state = [], list(grid.post_outage_state)
    for b, on in enumerate(target):  # the dead ones first: nothing changes electrically
        if on and b not in heads:
            state[b] = 1
            states.append(tuple(state))
    while heads:
        ok = next((h for h in heads if grid.is_feasible(state[:h] + [1] + state[h + 1:])), None)
        for h in ([ok] if ok is not None else list(heads)):  # none alone: the rest together, one step
            state[h] = 1
            heads.remove(h)
        states.append(tuple(state))
    return execute_plan(grid, states, decision_seconds=time.perf_counter() - start)
