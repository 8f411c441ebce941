"""The local budget screen: each agent skips the closes that its own
measurements say its island cannot carry, instead of asking and being refused.

DERs in one island share its demand in proportion to available kW, so every unit's output fraction
``f`` is the island's loading and the island has ``(1 - f) x A`` kW spare, ``A`` its available kW. An
agent does not know ``A``; it holds a lower bound, the largest of:
- its own DERs' available kW (its island holds them);
- the demand it has energized itself over ``f`` (that demand is part of the island's);
- after each of its own closes in the turn-taking fill (the only step that moves then), the kW it
  energized over the rise of ``f`` it measured; islands only grow while breakers close, so the
  largest such estimate stays a lower bound.
A close whose energized demand x (1 + ``margin``) exceeds ``(1 - f) x`` that bound is not asked for
(``margin``: losses and voltage-dependent loads). The screen is on total kW only; the per-phase limits
and the voltage band are left to the execution check. Everything it reads is in the agent's ``local``
observation and its microgrid's fixed layout.

With ``priority`` (``execution.fill=greedy_local_priority``) the screen holds back ordinary load only: a close
whose energized load weighs more than the base weight 1 on average (a critical section, or a priority
drawn by the scenario) is asked for even when the bound says it will not fit. The bound is a lower
bound, and an agent that has energized nothing itself can vouch for little beyond its own DERs, so
the plain screen keeps a small microgrid's critical section dark while the large ones fill the shared
budget with ordinary load; asking costs at worst one refused check.

With ``island`` (``policy=greedy_island_clock``) the agent is not on its own measurements alone: it reads
its island's available kW as the island's DERs would broadcast it (one number per island, the sum
over every microgrid joined to its own), so the bound is exact, and ``ISLAND_MARGIN`` replaces
``margin`` (an exact budget held back by 5 % keeps a close that fits within 1 % dark).
"""

from __future__ import annotations

import torch

from .execution import Choose, Screen

MARGIN = 0.05  # losses and voltage-dependent loads, over the rated demand a close energizes
RISE = 0.003  # the smallest rise of the output fraction an estimate is taken from
ISLAND_MARGIN = 0.0  # with the island's broadcast: losses are left to the execution check


class LocalBudget(Screen):
    """``choose`` with the screen: the closes that would not fit are added to its banned actions."""

    def __init__(self, env, choose: Choose, margin: float = MARGIN, priority: bool = False, island: bool = False):
        if env.observer.kind != "local":
            raise ValueError("local_budget reads the local observation: build the env with env.observation=local")
        self.env, self.choose, self.priority, self.island = env, choose, priority, island
        self.margin = ISLAND_MARGIN if island else margin
        self.base_weight = 1.0 / env.observer.weight_scale  # an ordinary load's weight, as observed
        grid = env.grid
        self.rating = {g: grid.base_der_kw[d] / max(float(grid.base_der_kw[d].sum()), 1e-9)
                       for g, d in env.observer.group_ders.items()}  # per own DER, over the group's rating
        self.layout = env.observer.layout
        self.reset()

    def reset(self) -> None:
        """A new restoration: forget the island estimates (and the screened policy its memory)."""
        self.estimate: dict[str, float] = {}
        self.asked: dict[str, tuple[float, float]] = {}
        getattr(self.choose, "reset", lambda: None)()

    def _read(self, group: str, observation: torch.Tensor):
        n, m = len(self.env.group_breakers[group]), len(self.rating[group])
        status = observation[:n].numpy() > 0.5
        demand = observation[2 * n:3 * n].numpy()  # over the group's DER rating, like every kW here
        available = float((observation[4 * n:4 * n + m].numpy() * self.rating[group]).sum())
        loading = float(observation[4 * n + m:4 * n + 2 * m].max()) if m else 1.0
        return n, status, demand, available, loading

    def _energizes(self, group: str, status, demand, i: int) -> float:
        return self.layout.energizes(group, status, demand, i)

    def island_available(self, group: str, observation: torch.Tensor) -> tuple[float, float]:
        """(the agent's lower bound on its island's available kW, its own DERs' available kW), both over
        its DER rating."""
        n, status, demand, available, loading = self._read(group, observation)
        if self.island:
            return island_available(self.env, group), available
        on = [self._live(group, status, i) for i in range(n)]
        served = float(demand[on].sum())
        bound = max(available, served * (1 - self.margin) / loading if loading > 1e-6 else 0.0, self.estimate.get(group, 0.0))
        return bound, available

    def spare(self, group: str, observation: torch.Tensor) -> float:
        """The island's spare kW this agent can vouch for (over its DER rating)."""
        loading = self._read(group, observation)[4]
        return max(1.0 - loading, 0.0) * self.island_available(group, observation)[0]

    def _live(self, group: str, status, i: int) -> bool:
        while i >= 0:
            if not status[i]:
                return False
            i = self.layout.parent[group][i]
        return True

    def __call__(self, group: str, observation: torch.Tensor, banned: set[int]) -> int:
        n, status, demand, _, loading = self._read(group, observation)
        spare = self.spare(group, observation)
        kw = {i: self._energizes(group, status, demand, i) for i in range(n) if not status[i]}
        weighted = demand * observation[3 * n:4 * n].numpy()  # with priority: the weighted demand
        over = {2 * i for i, k in kw.items() if k * (1 + self.margin) > spare
                and not (self.priority and k > 0 and self._energizes(group, status, weighted, i) > k * self.base_weight * (1 + 1e-6))}
        action = self.choose(group, observation, banned | over)
        i = action // 2
        self.asked[group] = (loading, kw.get(i, 0.0) if action % 2 == 0 and i < n else 0.0)
        return action

    def observe(self, group: str, observation: torch.Tensor) -> None:
        """After this agent's own executed close, alone in its step: learn the island's available kW."""
        before, kw = self.asked.get(group, (0.0, 0.0))
        loading = self._read(group, observation)[4]
        if kw > 0 and loading - before > RISE:
            self.estimate[group] = max(self.estimate.get(group, 0.0), kw / (loading - before))


def island_available(env, group: str) -> float:
    """The available kW of the island holding ``group``'s DERs (over the group's DER rating): what the
    island's DERs broadcast. A group whose DERs are dead counts its own."""
    grid, own = env.grid, env.observer.group_ders[group]
    ders = (grid.island_ders(env.observer.result.state, own[0]) or own) if own else own
    return float(grid.der_kw_cap[ders].sum()) / max(float(grid.base_der_kw[own].sum()), 1e-9)
