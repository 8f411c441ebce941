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
the share of the feeder's microgrids in the island. Before those three, one number per own breaker: the
reference unit's largest phase current after closing it, over its rated phase current, forecast by the agent
from the reference's broadcast terminal phasors and its share of the island's available kW (the other
units inject balanced power, so the close's unbalanced part and the reference's share of its balanced
part land on the reference), and its own microgrid's per-phase demand behind the breaker (one-line
diagram and meters): how much of the shared phase limit a close would take. Microgrids of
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
FORECAST_MARGIN = 0.05  # the phase screen's margin over the DER tolerance (the forecast is a linear estimate)
MESSAGES = 3  # per agent and step under communication=island: island budget headroom, reference phase loading, agent share


def phase_current_after(volts: np.ndarray, amps: np.ndarray, added: np.ndarray, share: float) -> np.ndarray:
    """A grid-forming reference's phase currents (A) after a close adding ``added`` (kVA per phase, rows per
    close) to its island: ``amps`` (the currents it injects) plus the close's unbalanced part and ``share``
    of its balanced part, at its terminal ``volts``; the other units inject balanced power."""
    unbalanced = added - (1.0 - share) * added.sum(axis=-1, keepdims=True) / 3
    return np.abs(amps + np.conj(unbalanced * 1000.0 / volts))


def reference_phasors(result: GridResult, d: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(terminal phase voltages, injected phase currents) of DER ``d`` in ``result``, or None (no 3-phase terminal)."""
    if not result.der_phase_volts or len(result.der_phase_volts[d]) < 6:
        return None
    v, c = np.asarray(result.der_phase_volts[d][:6]), np.asarray(result.der_phase_amps[d][:6])
    return v[0::2] + 1j * v[1::2], -(c[0::2] + 1j * c[1::2])


class OwnLayout:
    """Each agent's own breakers as its operator knows them (:meth:`Observer.parents`): which hangs behind which."""

    def __init__(self, parents: dict[str, list[int]]):
        self.parent = parents
        self.children = {g: [[c for c, p in enumerate(ps) if p == i] for i in range(len(ps))]
                         for g, ps in self.parent.items()}

    def energizes(self, group: str, status, values, i: int):
        """``values`` (per own breaker's section: a number, or a row such as per-phase kVA) summed over what
        a close of own breaker ``i`` energizes: 0 behind an open own breaker, else its section and what
        hangs on it through closed own breakers."""
        parent = self.parent[group][i]
        total = values[i] * 0
        if parent >= 0 and not status[parent]:
            return total
        stack = [i]
        while stack:
            j = stack.pop()
            total = total + values[j]
            stack += [c for c in self.children[group][j] if status[c]]
        return total


class Observer:
    def __init__(self, grid: RestorationGrid, actions: JointActions, kind: str, group_ders: dict[str, list[int]],
                 communication: str = "none"):
        self.grid, self.actions, self.kind, self.communication = grid, actions, kind, communication
        self.group_ders = group_ders
        self._der_kw = {g: max(float(grid.base_der_kw[d].sum()), 1e-9) for g, d in group_ders.items()}
        self.weight_scale = max(float(grid.base_load_weight.max()), 1.0)  # weights are observed over it
        self.layout = OwnLayout({g: self.parents(g) for g in actions.group_names})
        if communication == "island" and kind == "local":  # each section's per-phase layout of load
            self._base_kw = np.bincount(grid.load_section, weights=grid.base_load_kw, minlength=grid.n_sections)
            self._flows = grid.base_section_phase_power()
            self._behind = np.array([far for _, far in grid.breaker_sections], dtype=int)
        self.refresh()

    def size(self, group: str) -> int:
        n = len(self.actions.group_breakers[group])
        if self.kind == "paper":
            return n
        return 4 * n + 3 * len(self.group_ders[group]) + (n + MESSAGES if self.communication == "island" else 0)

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
        self._forecasts = (None, None, {})  # (result, state, per group its phase forecast)
        if hasattr(self, "_flows"):  # the active scenario's per-phase demand: base flows scaled by section demand
            kw = np.bincount(g.load_section, weights=g.load_rated_kw, minlength=g.n_sections)
            scale = np.divide(kw, self._base_kw, out=np.zeros_like(kw), where=self._base_kw > 0)
            self._phase_demand = self._flows * scale[:, None]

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
        n = len(self.actions.group_breakers[group])
        if label is None:
            return np.zeros(n + MESSAGES)
        headroom, loading, share = self._island_aggregates(state, result)[label]
        forecast = self.phase_forecast(group, state, result, label)
        return np.concatenate([forecast, [headroom / self._der_kw[group], loading, share]])

    @property
    def forecasts(self) -> bool:
        """Whether the island's phase forecasts exist and screen closes (island, local, per-phase DER limits)."""
        return hasattr(self, "_flows") and self.grid.spec.limits.der_rating == "per_phase"

    def phase_fits(self, state, result: GridResult) -> np.ndarray:
        """Per feeder breaker: False where closing it is forecast to overload its island reference's phase
        (beyond ``limits.der_tolerance`` and :data:`FORECAST_MARGIN`); True for every other breaker."""
        fits = np.ones(len(state), dtype=bool)
        tol = 1.0 + self.grid.spec.limits.der_tolerance + FORECAST_MARGIN
        for group in self.actions.group_names:
            label = self.island_of(group, state)
            if label is not None:
                breakers = self.actions.group_breakers[group]
                fits[breakers] = self.phase_forecast(group, state, result, label) <= tol
        return fits

    def phase_forecast(self, group: str, state, result: GridResult, label: int) -> np.ndarray:
        """Per own breaker: the island reference's largest phase current after closing it, over its rated
        phase current (module docstring); its present loading for a closed breaker or one that adds nothing.
        Once per group, state and solve: the observation and training's mask ask for the same."""
        key = tuple(int(s) for s in state)
        if self._forecasts[0] is not result or self._forecasts[1] != key:
            self._forecasts = (result, key, {})
        known = self._forecasts[2]
        if group not in known:
            known[group] = self._forecast(group, key, result, label)
        return known[group]

    def _forecast(self, group: str, state, result: GridResult, label: int) -> np.ndarray:
        g = self.grid
        _, members, reference = g._energized_islands(state)
        d = reference[label]
        now = float(np.clip(np.nan_to_num(result.der_phase_loading[d]), 0.0, 10.0))
        breakers = self.actions.group_breakers[group]
        phasors = reference_phasors(result, d)
        if phasors is None or not np.all(np.abs(phasors[0]) > 0):
            return np.full(len(breakers), now)
        status = [bool(state[b]) for b in breakers]
        demand = self._phase_demand[self._behind[breakers]]
        opened = [i for i, s in enumerate(status) if not s]
        out = np.full(len(breakers), now)
        if opened:
            added = np.array([self.layout.energizes(group, status, demand, i) for i in opened])
            cap = g.der_kw_cap[members[label]].sum()
            share = float(g.der_kw_cap[d] / cap) if cap > 0 else 0.0
            after = phase_current_after(phasors[0][None, :], phasors[1][None, :], added, share).max(axis=1)
            out[opened] = np.clip(after / g.der_rated_amps[d], 0.0, 10.0)
        return out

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
