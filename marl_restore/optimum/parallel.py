"""Per-scenario optima for many scenarios at once: worker processes (spawn), one grid each, scenarios
handed out one at a time; the result cache filled as ``solve_optimum`` fills it (same keys).

Every scenario is solved the same way whichever process takes it and whatever it solved before: its
own grid's scenario (``draw_scenario``), a MILP built for it alone (``ScenarioOptima`` with nothing
reused) and warm-started from the greedy (``policies.greedy_plan``, as task=evaluate's), so
``workers=1`` (in this process) and ``workers=N`` give the same summaries (tests/optimum/
test_parallel.py compares them field by field). A solve cut short by ``optimum.milp.time_limit`` is
the exception: where a ``bounded`` answer ends depends on the machine's speed.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor

from ..config import Config
from ..grid import RestorationGrid
from ..grid.scenario import Scenario, draw_scenario
from .signature import cache_secret

_WORKER: dict = {}  # per process: the config, its grid and its scenario sampler


def _greedy_state(grid: RestorationGrid):
    from ..policies.greedy import greedy_plan

    return greedy_plan(grid)["state"]


def _start(cfg: Config) -> None:
    from ..env.restoration import sampler

    _WORKER.clear()
    _WORKER.update(cfg=cfg, grid=RestorationGrid.from_config(cfg),
                   draws=sampler(cfg, cfg.scenarios.split, cfg.scenarios.seed))


def _solve(index: int | None) -> dict:
    """The optimum summary of scenario ``index`` (None: the spec's fixed case) in this process's grid."""
    from . import ScenarioOptima

    cfg, grid, draws = _WORKER["cfg"], _WORKER["grid"], _WORKER["draws"]
    if index is None or draws is None:
        grid.set_scenario(Scenario())
    else:
        draw_scenario(grid, draws, index)
    summary = ScenarioOptima.from_config(grid, cfg, warm_start=_greedy_state)()
    grid.set_scenario(Scenario())
    return summary


def fill_optima(cfg: Config, indices: Sequence[int | None], workers: int | None = None) -> list[dict]:
    """The optimum summaries of scenarios ``indices`` of ``cfg``'s scenario set (``cfg.scenario`` drawn
    for ``cfg.scenarios.split`` and ``seed``, as task=evaluate draws them; ``None``, or any index under
    ``scenario=fixed``, is the spec's fixed case), in the order given, each also written to the
    optimum cache when ``cfg.optimum.cache`` (signed: spawned workers read the key file this process
    made or checked, ``$MARL_RESTORE_CACHE_KEY`` passed on in their environment). ``workers`` (default
    ``cfg.optimum.workers``) spawned processes share the scenarios one at a time; 1 solves them here, one
    after another."""
    workers = cfg.optimum.workers if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"optimum.workers: expected at least 1, got {workers}")
    indices = list(indices)
    if cfg.optimum.cache:  # the key file made (or refused, one error line) here, before workers read it
        cache_secret()
    if workers == 1 or len(indices) <= 1:
        saved = dict(_WORKER)
        try:
            _start(cfg)
            return [_solve(i) for i in indices]
        finally:
            _WORKER.clear()
            _WORKER.update(saved)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(indices)), mp_context=context, initializer=_start,
                             initargs=(cfg,)) as pool:
        return list(pool.map(_solve, indices))
