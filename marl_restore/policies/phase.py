"""The own-phase screen (``execution.phase_screen=true``): an agent whose inverter carries its island's unbalance
skips the closes that its own phase measurements say would overload one of its phases, instead of
asking and being refused.

In an island the grid-forming reference unit takes every phase's share of a close that the other
units do not: they inject balanced power (equal on each phase), so at least the close's unbalanced
part, ``dS_ph - sum(dS) / 3`` per phase, lands on the reference. An agent can tell that its own unit is
that reference from its own terminal: its phase powers differ, where a balanced unit's are equal.
It then predicts each phase current after the close as ``I_ph + conj(unbalanced_ph / V_ph)`` from the
phasors its inverter measures, and skips the close when a phase would exceed its rated current. The
reference also takes its share of the balanced part: its own available kW over the island's, which the
agent bounds from below with the budget screen's estimate when it runs one (so the share is taken
large, and some closes that fit are held back); without one the share is taken as 0, which keeps the
prediction on the optimistic side, so the screen then rarely holds back a close that fits.
The per-phase demand of each own section is fixed layout (which phase each load hangs on, measured at
the section's boundary once with every breaker closed, scaled by the scenario's demand), as an
operator knows the one-line diagram and the loads of the microgrid he runs.

With ``island`` (``policy=greedy_island_clock``) the island's reference unit broadcasts its phasors and
every DER its available kW: each agent screens its closes against the reference of its island,
whichever microgrid runs it, with the reference's exact share of the balanced part.
"""

from __future__ import annotations

import numpy as np
import torch

from ..errors import ConfigError
from ..env.observations import phase_current_after, reference_phasors
from .execution import Choose, Screen

UNBALANCE = 1e-3  # relative spread of a unit's phase powers above which it carries its island's unbalance


class PhaseScreen(Screen):
    """``choose`` with the screen: the closes that would overload an own phase are added to its banned actions."""

    def __init__(self, env, choose: Choose, bound=None, island: bool = False):
        """``bound``: a :class:`~marl_restore.policies.budget.LocalBudget` whose lower bound on the island's
        available kW gives the reference's share of a close's balanced part (default: ``choose`` if it
        is one; without one the share is taken as 0)."""
        grid = env.grid
        if grid.spec.limits.der_rating != "per_phase":
            raise ConfigError("phase_screen: the case checks DER limits on total kVA (feeder.der_rating=total), "
                              "not per phase")
        self.env, self.choose, self.island = env, choose, island
        self.bound = bound if bound is not None else (choose if hasattr(choose, "island_available") else None)
        self.base_kw = np.bincount(grid.load_section, weights=grid.base_load_kw, minlength=grid.n_sections)
        self.flows = grid.base_section_phase_power()  # kVA per section and phase
        behind = np.array([far for _, far in grid.breaker_sections])
        self.group_behind = {g: behind[b] for g, b in env.group_breakers.items()}
        self.layout = env.observer.layout
        self._units: tuple = (None, None)  # (state, per own DER: its reference phasors or None)
        self.refresh()

    def refresh(self) -> None:
        """The active scenario's per-phase demand: the base flows scaled by each section's demand."""
        grid = self.env.grid
        kw = np.bincount(grid.load_section, weights=grid.load_rated_kw, minlength=grid.n_sections)
        scale = np.divide(kw, self.base_kw, out=np.zeros_like(kw), where=self.base_kw > 0)
        self.demand = self.flows * scale[:, None]
        self._units = (None, None)

    def reset(self) -> None:
        self.refresh()  # execute() resets at the start of every restoration, after set_scenario
        getattr(self.choose, "reset", lambda: None)()

    def observe(self, group: str, observation: torch.Tensor) -> None:
        getattr(self.choose, "observe", lambda g, o: None)(group, observation)

    def _reference(self, result, d: int):
        """(phase voltages, injected currents) of DER ``d`` when it carries its island's unbalance, else None."""
        phasors = reference_phasors(result, d)
        if phasors is None:
            return None
        v, amps = phasors
        power = v * np.conj(amps)
        if not np.all(np.abs(v) > 0) or np.max(np.abs(power - power.mean())) <= UNBALANCE * abs(power.mean()):
            return None  # dead, or balanced
        return v, amps

    def overloads(self, group: str, observation: torch.Tensor) -> set[int]:
        """The close actions of ``group`` its own measurements (with ``island``: its island's broadcast)
        say would overload a reference unit's phase."""
        env, result = self.env, self.env.observer.result
        grid, own = env.grid, env.observer.group_ders[group]
        if self._units[0] != result.state:  # what each inverter measures changes only with the state
            self._units = (result.state, {})
        units = self._units[1]
        ders = (grid.island_ders(result.state, own[0]) if own else []) if self.island else own
        for d in ders:
            if d not in units:
                units[d] = self._reference(result, d)
        references = [(d, units[d]) for d in ders if units[d] is not None]
        if not references:
            return set()
        n = len(env.group_breakers[group])
        status = observation[:n].numpy() > 0.5
        live = grid.energized_sections(result.state)  # a breaker's relay sees whether its line side is live
        closes = [i for i, b in enumerate(env.group_breakers[group])
                  if not status[i] and grid.breaker_sections[b][0] in live]
        if not closes:
            return set()
        demand = self.demand[self.group_behind[group]]  # per own breaker's section and phase
        added = np.array([self.layout.energizes(group, status, demand, i) for i in closes])
        over = set()
        tol = 1.0 + grid.spec.limits.der_tolerance
        own_share = None if self.island else self._own_share(group, observation)
        for d, (v, amps) in references:
            share = self._island_share(d, ders) if self.island else own_share
            after = phase_current_after(v[None, :], amps[None, :], added, share).max(axis=1)
            over |= {2 * i for i, a in zip(closes, after) if a > grid.der_rated_amps[d] * tol}
        return over

    def _island_share(self, d: int, ders: list[int]) -> float:
        """Reference ``d``'s exact share of a close's balanced part, from the island's broadcast."""
        cap = self.env.grid.der_kw_cap
        total = float(cap[ders].sum())
        return float(cap[d]) / total if total > 0 else 0.0

    def _own_share(self, group: str, observation: torch.Tensor) -> float:
        """An own reference's share of a close's balanced part: own available kW over the budget screen's
        lower bound on the island's, or 0 without one."""
        if self.bound is None:
            return 0.0
        island, own = self.bound.island_available(group, observation)
        return min(own / island, 1.0) if island > 0 else 0.0

    def __call__(self, group: str, observation: torch.Tensor, banned: set[int]) -> int:
        return self.choose(group, observation, banned | self.overloads(group, observation))


def phase_screened(env, choose: Choose | None, on: bool, bound=None, island: bool = False) -> Choose | None:
    """``choose`` behind the own-phase screen when ``on`` (``None`` stays ``None``)."""
    return PhaseScreen(env, choose, bound, island) if on and choose is not None else choose
