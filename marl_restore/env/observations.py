"""What each agent observes, from its own microgrid only (decentralized execution needs nothing else).

``paper``: its breakers' status (float 0/1, spec order), the paper's observation.
``local``: that, then per breaker whether it is out of service (1 = may not close), the rated demand
of the section behind it (kW, over the group's DER kW rating) and that section's mean priority weight
(over the case's largest spec weight); then per own DER its available kW as a fraction of its rating
its present output as a fraction of what is available, and its largest phase current over its
rated phase current (the per-phase limit it must keep). DERs in one island share demand in
proportion to available kW (droop), so that output fraction is the island's loading: a local
measurement of the shared budget that needs no communication.

With ``communication: island`` (observation ``local``), the controllers of the microgrids energized
together in one electrical island (joined through closed breakers) share :data:`MESSAGES` numbers each
step, appended to each one's observation: the island's budget headroom (its DERs' available kW, within
the DER tolerance, less its energized rated load; over the receiver's own DER kW rating, the unit its
section demands are observed in, so a close fits the budget when the demand behind it is at most the
headroom), its grid-forming reference unit's largest phase current over its rated phase current, and
the share of the feeder's microgrids in the island. Microgrids of
different islands share nothing; a microgrid in no energized island hears zeros. Execution then lets
each island agree which agent acts (its bids: :mod:`marl_restore.policies.island`).

Each agent also knows its microgrid's fixed layout (:meth:`Observer.parents`): which of its breakers
hangs behind which, as an operator knows the one-line diagram of the microgrid he runs.
"""

from __future__ import annotations

import numpy as np
import torch

from ..grid import GridResult, RestorationGrid
from .actions import JointActions

KINDS = ("paper", "local")
MESSAGES = 3  # per agent and step under communication=island: island budget headroom, reference phase loading, agent share


class Observer:
    def __init__(self, grid: RestorationGrid, actions: JointActions, kind: str, group_ders: dict[str, list[int]],
                 communication: str = "none"):
        self.grid, self.actions, self.kind, self.communication = grid, actions, kind, communication
        self.group_ders = group_ders
        self._der_kw = {g: max(float(grid.base_der_kw[d].sum()), 1e-9) for g, d in group_ders.items()}
        self.weight_scale = max(float(grid.base_load_weight.max()), 1.0)  # weights are observed over it
        self.refresh()

    def size(self, group: str) -> int:
        n = len(self.actions.group_breakers[group])
        if self.kind == "paper":
            return n
        return 4 * n + 3 * len(self.group_ders[group]) + (MESSAGES if self.communication == "island" else 0)

    def parents(self, group: str) -> list[int]:
        """Per own breaker, the local index of the own breaker whose far section it hangs on, or -1."""
        behind = {far: b for b, (_, far) in enumerate(self.grid.breaker_sections)}
        breakers = self.actions.group_breakers[group]
        local = {b: i for i, b in enumerate(breakers)}
        return [local.get(behind.get(self.grid.breaker_sections[b][0]), -1) for b in breakers]

    def refresh(self) -> None:
        """Per-scenario facts (call after ``grid.set_scenario``): demand, weights, out-of-service flags."""
        g, n = self.grid, len(self.grid.breaker_names)
        own = g.load_breaker >= 0
        kw = np.bincount(g.load_breaker[own], weights=g.load_rated_kw[own], minlength=n)
        weighted = np.bincount(g.load_breaker[own], weights=(g.load_rated_kw * g.load_weight)[own], minlength=n)
        self._demand = kw
        self._weight = np.divide(weighted, kw, out=np.zeros(n), where=kw > 0) / self.weight_scale
        self._out = np.isin(np.arange(n), list(g.forbidden)).astype(float)
        self._available = g.der_kw_cap / np.maximum(g.base_der_kw, 1e-9)
        self._fixed = {}  # per group: what its observation holds that only the scenario changes
        for group, d in self.group_ders.items():
            b = self.actions.group_breakers[group]
            self._fixed[group] = np.concatenate([self._out[b], self._demand[b] / self._der_kw[group], self._weight[b],
                                                 self._available[d]])
        self._measured = (None, None, None)  # (result, every DER's output fraction, its phase loading)

    def _measure(self, result: GridResult) -> tuple[np.ndarray, np.ndarray]:
        if self._measured[0] is not result:  # every agent reads the same instruments of one state
            output = np.asarray(result.der_kw) / np.maximum(self.grid.der_kw_cap, 1e-9)
            phase = np.clip(np.nan_to_num(np.asarray(result.der_phase_loading)), 0.0, 10.0)  # a 0-kVA DER: inf
            self._measured = (result, np.nan_to_num(output), phase)
        return self._measured[1], self._measured[2]

    def __call__(self, group: str, state: torch.Tensor, result: GridResult) -> torch.Tensor:
        self.result = result  # what an agent's own instruments measure now (the own-phase screen reads its DERs')
        status = self.actions.observation(group, state)
        if self.kind == "paper":
            return status
        d = self.group_ders[group]
        output, phase = self._measure(result)
        parts = [self._fixed[group], output[d], phase[d]]
        if self.communication == "island":
            parts.append(self.messages(group, tuple(state.tolist()), result))
        return torch.cat([status, torch.from_numpy(np.concatenate(parts).astype(np.float32))])

    def island_of(self, group: str, state) -> int | None:
        """The label of the energized island holding the group's DERs in ``state`` (None: in none)."""
        island_of, members, _ = self.grid._energized_islands(state)
        labels = {int(island_of[self.grid.der_section[i]]) for i in self.group_ders[group]}
        return next((k for k in sorted(labels) if k in members), None)

    def islands(self, state) -> list[list[str]]:
        """The groups energized together, per island (a group in no energized island alone), in group order."""
        found: dict = {}
        for group in self.actions.group_names:
            label = self.island_of(group, state)
            found.setdefault(("island", label) if label is not None else ("alone", group), []).append(group)
        return list(found.values())

    def messages(self, group: str, state, result: GridResult) -> np.ndarray:
        """What the group hears from its island (module docstring): its island's data only."""
        label = self.island_of(group, state)
        if label is None:
            return np.zeros(MESSAGES)
        headroom, loading, share = self._island_aggregates(state, result)[label]
        return np.array([headroom / self._der_kw[group], loading, share])

    def _island_aggregates(self, state, result: GridResult) -> dict:
        """Per energized island of ``state``: headroom kW, reference phase loading, agent share; once per
        state, as every member hears the same."""
        if getattr(self, "_heard", (None,))[0] is not result:
            g = self.grid
            island_of, members, reference = g._energized_islands(state)
            _, phase = self._measure(result)
            labels = [self.island_of(h, state) for h in self.actions.group_names]
            out = {}
            for label in members:
                load = float(g.load_rated_kw[island_of[g.load_section] == label].sum())
                headroom = float(g.der_kw_cap[members[label]].sum()) * (1.0 + g.spec.limits.der_tolerance) - load
                out[label] = (headroom, phase[reference[label]], labels.count(label) / len(labels))
            self._heard = (result, out)
        return self._heard[1]
