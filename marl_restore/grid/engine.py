"""The restoration grid: one OpenDSS engine built from a feeder spec, evaluated per breaker state.

Islanded model (see ``feeders/*.yaml`` for the choices per case):
- After the outage the substation is disconnected and every breaker is open.
- In each electrical island the largest grid-forming DER is the voltage reference (a stiff
  ``Vsource`` behind an ideal switch); every other DER in the island is a PQ ``Generator``
  that takes its kW-rating share of the island's demand (droop-equivalent sharing), found by a
  short fixed-point iteration on the reference unit's output.
- Islands without a grid-forming DER stay dead. Loads on a microgrid core (no breaker between them
  and a grid-forming DER) are energized from the first step: always on, drawing on the DER budget.
  Loads no DER can reach in any breaker state are disabled (outside the restoration).
- DER limits: kW, and either every phase current within the rated current (``der_rating:
  per_phase``, kVA / phases at nominal voltage, as an inverter's current limit trips) or the
  three-phase kVA alone (``total``).
- Regulator taps and capacitor controls are held static (``controlmode=off``) so a breaker state
  fully determines the power flow, which is what makes the per-state cache exact.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np

from .bounds import BoundReads
from .circuit import Circuit
from .powerflow import GridResult, PowerFlow, violation
from .scenario import Scenario
from .spec import FeederSpec, load_spec

__all__ = ["GridResult", "RestorationGrid"]


class RestorationGrid(PowerFlow, BoundReads, Circuit):
    """A feeder spec compiled into its own OpenDSS engine, evaluated per breaker state with caches."""

    def __init__(self, spec: FeederSpec | str | Path, *, feeders_root: str | None = None,
                 verify_feeders: bool = True, coupling: str | None = None, der_rating: str | None = None,
                 weights: str = "spec", cache_size: int = 1 << 16, budget_screen: bool = True):
        """``coupling``, ``der_rating``: override the spec's (None keeps it); ``weights``: ``spec`` (the
        spec's load priorities) or ``uniform`` (every load weighs 1). ``cache_size=0`` turns every cache
        off (each call solves); ``budget_screen=False`` makes every feasibility check a power flow
        (``within_budget`` always True): both for benchmarks."""
        spec = (spec if isinstance(spec, FeederSpec) else load_spec(spec)).with_weights(weights)
        spec = spec.with_coupling(coupling) if coupling else spec
        super().__init__(spec.with_der_rating(der_rating) if der_rating else spec, feeders_root, verify_feeders)
        self.budget_screen = bool(budget_screen)
        self._applied = [None] * len(self.breaker_names)
        self._applied_gfm: dict[str, bool] = {}
        self.scenario, self.forbidden = Scenario(), frozenset()
        # Two cache levels, both keyed by the scenario too: breaker state -> result, and the solve per
        # electrically distinct state.
        self._solve_cached = functools.lru_cache(maxsize=cache_size)(lambda key, s: self._solve(s))
        self._evaluate_cached = functools.lru_cache(maxsize=cache_size)(lambda key, s: self._evaluate(s))
        self._feasible_cached = functools.lru_cache(maxsize=cache_size)(lambda key, s: self._feasible(s))
        self._budget_cached = functools.lru_cache(maxsize=cache_size)(
            lambda key, s: not self.over_budget(s) and not self._out_of_service(s))
        self.reset()

    @classmethod
    def from_config(cls, cfg, **overrides) -> "RestorationGrid":
        """The grid of a :class:`marl_restore.config.Config`'s ``feeder`` and ``feeders`` sections;
        ``overrides``: other keywords (the benchmark's)."""
        feeder = cfg.feeder
        kwargs = {"feeders_root": cfg.feeders.root, "verify_feeders": cfg.feeders.verify, "coupling": feeder.coupling,
                  "der_rating": feeder.der_rating, "weights": feeder.weights, "cache_size": feeder.cache_size}
        return cls(feeder.spec, **{**kwargs, **overrides})

    def set_scenario(self, scenario: Scenario) -> None:
        """Make ``scenario`` the active one: DER available kW, load demand (written to OpenDSS), priority
        weights and the breakers that may not close. Results stay cached per scenario."""
        n_der, n_load = len(self.der_names), len(self.load_names)
        for name, values, n in (("der_available", scenario.der_available, n_der),
                                ("load_scale", scenario.load_scale, n_load), ("weights", scenario.weights, n_load)):
            if values is not None and len(values) != n:
                raise ValueError(f"scenario.{name}: {len(values)} values, the case has {n}")
        bad = [s for s in scenario.faulted if not 0 <= s < self.n_sections] + [
            b for b in scenario.stuck_open if not 0 <= b < len(self.breaker_names)]
        if bad:
            raise ValueError(f"scenario: section or breaker index {bad[0]} is outside the case")
        self.der_kw_cap = self.base_der_kw * np.asarray(scenario.der_available or np.ones(n_der))
        scale = np.asarray(scenario.load_scale or np.ones(n_load))
        kw, kvar = self.base_load_kw * scale, self.base_load_kvar * scale
        for i in np.flatnonzero((kw != self.load_rated_kw) | (kvar != self.load_rated_kvar)):
            self.dss.Loads.Name(self.load_names[i])
            self.dss.Loads.kW(float(kw[i]))
            self.dss.Loads.kvar(float(kvar[i]))
        self.load_rated_kw, self.load_rated_kvar = kw, kvar
        self._last_solve = None  # the engine's solution is of the last scenario's demand
        self.load_weight = np.asarray(scenario.weights) if scenario.weights is not None else self.base_load_weight
        self.forbidden = frozenset(scenario.stuck_open) | {
            b for b, ends in enumerate(self._breaker_ends) if set(ends) & scenario.faulted}
        self.scenario = scenario

    def _out_of_service(self, state: tuple[int, ...]) -> list[str]:
        return [self.breaker_names[b] for b in sorted(self.forbidden) if state[b]]

    def within_budget(self, state) -> bool:
        """``not over_budget(state)`` and no out-of-service breaker closed, cached: the necessary
        condition alone, no power flow (always True when built with ``budget_screen=False``)."""
        return not self.budget_screen or self._budget_cached(self.scenario.key, tuple(int(s) for s in state))

    def flips_within_budget(self, state) -> np.ndarray:
        """``within_budget`` of every single-breaker flip of ``state`` (spec order): the closes screened
        in one pass (``closes_over_budget``), the opens one by one (an open may split an island)."""
        state = tuple(int(s) for s in state)
        ok = np.ones(len(state), dtype=bool)
        if not self.budget_screen:
            return ok
        closes = [b for b, s in enumerate(state) if not s]
        for b in (b for b, s in enumerate(state) if s):
            ok[b] = self.within_budget(state[:b] + (0,) + state[b + 1:])
        if closes:
            ok[closes] = ~self.closes_over_budget(state, closes)
            if any(state[b] for b in self.forbidden):
                ok[closes] = False
            ok[[b for b in closes if b in self.forbidden]] = False
        return ok

    def is_feasible(self, state) -> bool:
        """``evaluate(state).feasible``, skipping the power flow when the budget screen decides."""
        return self._feasible_cached(self.scenario.key, tuple(int(s) for s in state))

    def _feasible(self, state: tuple[int, ...]) -> bool:
        return self.within_budget(state) and self.evaluate(state).feasible

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, state) -> GridResult:
        """Cached: the same breaker state, or one with the same power flow (``canonical``), returns
        the stored result without solving again."""
        return self._evaluate_cached(self.scenario.key, tuple(int(s) for s in state))

    def _evaluate(self, state: tuple[int, ...]) -> GridResult:
        canonical = self.canonical(state)
        result = self._solve_cached(self.scenario.key, canonical)
        return self._with_service(result if canonical == state else dataclasses.replace(result, state=state))

    def evaluate_fresh(self, state, since: GridResult | None = None) -> GridResult:
        """A fresh solve of ``state``. ``since``: a feasible fresh result of the active scenario (the
        state being left); a ``state`` with its power flow (``canonical`` equal: it only switches
        breakers between dead sections, which carry nothing) reuses its solve."""
        state = tuple(int(s) for s in state)
        if since is not None and since.feasible and self._switches_dead_only(since.state, state):
            return self._with_service(dataclasses.replace(since, state=state))
        return self._with_service(self._solve(state))

    def _switches_dead_only(self, before: tuple[int, ...], after: tuple[int, ...]) -> bool:
        """Every breaker switched from ``before`` to ``after`` has both ends dead in ``before`` (merging
        or splitting dead islands leaves them dead: ``canonical`` is unchanged)."""
        live = self.energized_sections(before)
        return all(a not in live and b not in live
                   for (a, b), x, y in zip(self._breaker_ends, before, after) if x != y)

    def explain(self, state) -> list[dict]:
        """Every violated limit of ``state``, named (see PowerFlow.explain), out-of-service breakers first."""
        state = tuple(int(s) for s in state)
        closed = [b for b in sorted(self.forbidden) if state[b]]
        return [violation(f"out_of_service:{self.breaker_names[b]}", element=self._breaker_elements[b],
                          section=self._breaker_ends[b][1]) for b in closed] + super().explain(state)

    def _with_service(self, result: GridResult) -> GridResult:
        """A closed out-of-service breaker makes any state infeasible (no power flow changes that)."""
        closed = self._out_of_service(result.state)
        if not closed:
            return result
        return dataclasses.replace(result, feasible=False,
                                   violations=(*(f"out_of_service:{b}" for b in closed), *result.violations))

    def cache_info(self):
        """Hits and misses of ``evaluate`` per breaker state (``solve_cache_info``: actual solves)."""
        return self._evaluate_cached.cache_info()

    def solve_cache_info(self):
        return self._solve_cached.cache_info()

    def cache_clear(self) -> None:
        self._solve_cached.cache_clear()
        self._evaluate_cached.cache_clear()
        self._feasible_cached.cache_clear()
        self._budget_cached.cache_clear()

    def reset(self) -> GridResult:
        """Back to the post-outage state (every breaker open), solved in the engine."""
        return self.evaluate_fresh(self.post_outage_state)

