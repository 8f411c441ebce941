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

from .circuit import Circuit
from .powerflow import GridResult, PowerFlow
from .spec import FeederSpec, load_spec

__all__ = ["GridResult", "RestorationGrid"]


class RestorationGrid(PowerFlow, Circuit):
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
        # Two cache levels: breaker state -> result, and the solve per electrically distinct state.
        self._solve_cached = functools.lru_cache(maxsize=cache_size)(self._solve)
        self._evaluate_cached = functools.lru_cache(maxsize=cache_size)(self._evaluate)
        self._feasible_cached = functools.lru_cache(maxsize=cache_size)(self._feasible)
        self._budget_cached = functools.lru_cache(maxsize=cache_size)(lambda s: not self.over_budget(s))
        self.reset()

    @classmethod
    def from_config(cls, cfg, **overrides) -> "RestorationGrid":
        """The grid of a :class:`marl_restore.config.Config`'s ``feeder`` and ``feeders`` sections;
        ``overrides``: other keywords (the benchmark's)."""
        feeder = cfg.feeder
        kwargs = {"feeders_root": cfg.feeders.root, "verify_feeders": cfg.feeders.verify, "coupling": feeder.coupling,
                  "der_rating": feeder.der_rating, "weights": feeder.weights, "cache_size": feeder.cache_size}
        return cls(feeder.spec, **{**kwargs, **overrides})

    def within_budget(self, state) -> bool:
        """``not over_budget(state)``, cached: the necessary condition alone, no power flow
        (always True when the grid was built with ``budget_screen=False``)."""
        return not self.budget_screen or self._budget_cached(tuple(int(s) for s in state))

    def is_feasible(self, state) -> bool:
        """``evaluate(state).feasible``, skipping the power flow when the budget screen decides."""
        return self._feasible_cached(tuple(int(s) for s in state))

    def _feasible(self, state: tuple[int, ...]) -> bool:
        return self.within_budget(state) and self.evaluate(state).feasible

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, state) -> GridResult:
        """Cached: the same breaker state, or one with the same power flow (``canonical``), returns
        the stored result without solving again."""
        return self._evaluate_cached(tuple(int(s) for s in state))

    def _evaluate(self, state: tuple[int, ...]) -> GridResult:
        canonical = self.canonical(state)
        result = self._solve_cached(canonical)
        return result if canonical == state else dataclasses.replace(result, state=state)

    def evaluate_fresh(self, state) -> GridResult:
        return self._solve(tuple(int(s) for s in state))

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

