"""Outage scenarios: what differs between one restoration and the next on the same feeder.

A :class:`Scenario` holds, against the spec's base case: each DER's available fraction of its kW
rating (irradiance, fuel), each load's demand multiplier (kW and kvar together), each load's priority
weight, breakers out of service (stuck open) and faulted sections (damaged: they stay de-energized, so
no breaker may connect them). ``Scenario()`` is the base case itself.

:func:`draw_scenario` draws one from a :class:`ScenarioSampler` with numpy's SeedSequence, so scenario
``i`` of a split is the same on every machine and the splits are disjoint by construction: ``train``,
``test`` and ``val`` are separate spawn keys of the same root seed, ``(split, i)``, never the same stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SPLITS = {"train": 0, "test": 1, "val": 2, "teacher": 3}  # val: the training run's own checks; teacher: its demonstrations


@dataclass(frozen=True)
class Scenario:
    der_available: tuple[float, ...] | None = None  # per DER (spec order): fraction of its kW rating
    load_scale: tuple[float, ...] | None = None  # per load (grid.load_names order): demand multiplier
    weights: tuple[float, ...] | None = None  # per load: priority weight (None: the spec's)
    stuck_open: frozenset[int] = frozenset()  # breakers out of service (cannot close)
    faulted: frozenset[int] = frozenset()  # sections that stay de-energized
    name: str = "base"

    @property
    def key(self) -> tuple:
        """Hashable identity for the power-flow caches."""
        return (self.der_available, self.load_scale, self.weights, tuple(sorted(self.stuck_open)),
                tuple(sorted(self.faulted)))


@dataclass(frozen=True)
class ScenarioSampler:
    """The distribution (every field a documented range or probability; see conf/scenario/)."""

    der_available: tuple[float, float] = (1.0, 1.0)  # uniform per DER
    load_scale: tuple[float, float] = (1.0, 1.0)  # uniform per load
    priority_probability: float = 0.0  # per non-critical breaker section: becomes a priority ...
    priority_weight: tuple[float, float] = (1.0, 1.0)  # ... with a weight drawn uniformly here
    stuck_open: float = 0.0  # per breaker: out of service
    faulted: float = 0.0  # per breaker section: damaged
    seed: int = 0
    split: str = "train"


MAX_DRAWS = 100  # redraws of one scenario index whose post-outage state (cores alone) is infeasible


def draw_scenario(grid, sampler: ScenarioSampler, index: int) -> Scenario:
    """Scenario ``index`` of the sampler's split for ``grid`` (a RestorationGrid): the first draw of
    the stream ``(split, index, attempt)`` under which the post-outage state is feasible (the cores
    alone fit their DERs), so every scenario has a restoration to make. Leaves the grid on it."""
    for attempt in range(MAX_DRAWS):
        scenario = _draw(grid, sampler, np.random.default_rng(
            np.random.SeedSequence(sampler.seed, spawn_key=(SPLITS[sampler.split], index, attempt))), index)
        grid.set_scenario(scenario)
        if grid.is_feasible(grid.post_outage_state):
            return scenario
    raise ValueError(f"scenario {sampler.split}-{index}: no draw in {MAX_DRAWS} leaves the microgrid cores feasible")


def _draw(grid, sampler: ScenarioSampler, rng: np.random.Generator, index: int) -> Scenario:
    """Loads behind one breaker share a drawn priority; critical loads (the spec's weight above 1) keep
    theirs; a faulted section is the one behind a breaker."""
    n_der, n_load, n_brk = len(grid.der_names), len(grid.load_names), len(grid.breaker_names)
    available = rng.uniform(*sampler.der_available, n_der)
    scale = rng.uniform(*sampler.load_scale, n_load)
    weights = grid.base_load_weight.copy()
    breaker_of = grid.load_breaker
    promote = rng.random(n_brk) < sampler.priority_probability
    drawn = rng.uniform(*sampler.priority_weight, n_brk)
    for i, b in enumerate(breaker_of):
        if b >= 0 and promote[b] and weights[i] <= 1.0:
            weights[i] = drawn[b]
    stuck = rng.random(n_brk) < sampler.stuck_open
    faulted = rng.random(n_brk) < sampler.faulted  # the section behind breaker b
    behind = [far for _, far in grid.breaker_sections]
    return Scenario(der_available=tuple(np.round(available, 6).tolist()), load_scale=tuple(np.round(scale, 6).tolist()),
                    weights=tuple(np.round(weights, 6).tolist()), stuck_open=frozenset(np.flatnonzero(stuck).tolist()),
                    faulted=frozenset(behind[b] for b in np.flatnonzero(faulted)), name=f"{sampler.split}-{index}")
