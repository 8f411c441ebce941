"""Power flow of a breaker state: the islanded dispatch (each island's largest grid-forming DER is
the reference, the others take their kW-rating share of its demand, found by a short fixed-point
iteration), then the reads (served kW, losses, voltages, element loading, DER outputs and phase
currents) and the limit checks, named per element on request.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DISPATCH_ROUNDS = 8


@dataclass(frozen=True)
class GridResult:
    """Everything one breaker state does to the feeder, read from one OpenDSS solve."""

    state: tuple[int, ...]
    converged: bool
    feasible: bool
    violations: tuple[str, ...]
    restored_kw: float  # served, from OpenDSS (generation minus losses)
    restored_weighted: float  # the paper's objective: sum of rated kW x weight of energized loads
    restored_rated_kw: float  # rated kW of energized loads, unweighted
    losses_kw: float
    der_kw: tuple[float, ...]  # per DER, spec order
    der_kvar: tuple[float, ...]
    der_phase_loading: tuple[float, ...]  # per DER: largest phase current over the rated phase current
    v_min: float  # over energized nodes, pu
    v_max: float
    max_line_loading: float  # percent of the rating the limits use
    max_transformer_loading: float
    energized_loads: tuple[str, ...]
    # per DER, its terminal's conductor voltages (V) and the currents into the element (A), as its inverter
    # measures them: OpenDSS's flat (re, im, re, im, ...) lists, kept raw (this runs on every solve)
    der_phase_volts: tuple[tuple[float, ...], ...] = ()
    der_phase_amps: tuple[tuple[float, ...], ...] = ()


def violation(limit: str, *, element: str | None = None, der: str | None = None, phase: int | None = None,
               value: float | None = None, limit_value: float | None = None, section: int | None = None) -> dict:
    plain = (lambda x: None if x is None else x.item() if hasattr(x, "item") else x)
    return {"limit": limit, "element": element, "der": der, "phase": plain(phase), "value": plain(value),
            "limit_value": plain(limit_value), "section": plain(section)}



class PowerFlow:
    """Mixed into :class:`marl_restore.grid.RestorationGrid`: solves on its circuit's OpenDSS context."""

    def explain(self, state) -> list[dict]:
        """Every violated limit of ``state``, named, from a fresh solve: dicts with ``limit`` (a kind as
        in ``GridResult.violations``), ``element`` (node, line or transformer), ``der``, ``phase``,
        ``value``, ``limit_value`` and ``section``; empty when the state is feasible."""
        state = tuple(int(s) for s in state)
        last = getattr(self, "_last_solve", None)
        if last is not None and last[0] in (state, self.canonical(state)):
            result = last[1]  # the engine still holds this state's solution (a check just solved it)
        else:
            result = self._solve(state)  # the engine now holds this state's solution
        if not result.converged:
            return [violation("convergence")]
        dss, lim = self.dss, self.spec.limits
        island_of, members, reference = self._energized_islands(state)
        energized = np.isin(self._node_section, np.flatnonzero(np.isin(island_of, list(members))))
        vmag = np.asarray(dss.Circuit.AllBusMagPu())
        out = []
        for kind, bad, bound in (("voltage_low", vmag < lim.voltage_pu[0], lim.voltage_pu[0]),
                                 ("voltage_high", vmag > lim.voltage_pu[1], lim.voltage_pu[1])):
            out += [violation(kind, element=self._node_names[n], value=vmag[n], limit_value=bound,
                               section=self._node_section[n]) for n in np.flatnonzero(energized & bad)]
        pct = self._loading_pct()
        for n in np.flatnonzero(pct > 100.0):
            kind = "line_rating" if self._line_mask[n] else "transformer_rating"
            out.append(violation(kind, element=self._pd_names[n], value=pct[n], limit_value=100.0,
                                  section=self._pd_section[n]))
        tol = 1.0 + lim.der_tolerance
        refs = set(reference.values())
        for i, name in enumerate(self.der_names):
            section = self.der_section[i]
            if result.der_kw[i] > self.der_kw_cap[i] * tol:
                out.append(violation(f"der_kw:{name}", der=name, value=result.der_kw[i],
                                      limit_value=self.der_kw_cap[i], section=section))
            kva = math.hypot(result.der_kw[i], result.der_kvar[i])
            if lim.der_rating == "total" and kva > self.der_kva_cap[i] * tol:
                out.append(violation(f"der_kva:{name}", der=name, value=kva, limit_value=self.der_kva_cap[i],
                                      section=section))
            if lim.der_rating == "per_phase":
                dss.Circuit.SetActiveElement(f"vsource.{name}_gfm" if i in refs else f"generator.{name}")
                amps = dss.CktElement.CurrentsMagAng()[0:2 * len(self.der_nodes[i]):2]
                out += [violation(f"der_phase:{name}", der=name, phase=phase, value=a,
                                   limit_value=self.der_rated_amps[i], section=section)
                        for phase, a in zip(self.der_nodes[i], amps) if a > self.der_rated_amps[i] * tol]
        return out


    def base_section_phase_power(self) -> np.ndarray:
        """:meth:`section_phase_power` with every breaker closed, in the spec's own case (base demand): each
        section's per-phase layout of load, as an operator knows it; solved once per grid, the active
        scenario kept."""
        if getattr(self, "_base_phase_power", None) is None:
            active = self.scenario
            self.set_scenario(type(active)())
            try:
                self._base_phase_power = self.section_phase_power((1,) * len(self.breaker_names))
            finally:
                self.set_scenario(active)
                self.reset()
        return self._base_phase_power

    def section_phase_power(self, state) -> np.ndarray:
        """Complex power (kW + j kvar) flowing into each section per phase (columns: phases 1-3) from
        outside it (breakers, ties, DER units) in a fresh solve of ``state``: what the section's loads,
        shunts and losses take on each phase, seen at its boundary. Shape (n_sections, 3)."""
        self._solve(tuple(int(s) for s in state))
        dss = self.dss
        out = np.zeros((self.n_sections, 3), dtype=complex)
        boundary = [*self._breaker_elements, *(e.lower() for e in self.spec.ties),
                    *(f"line.{d.name}_gfm" for d in self.spec.ders if d.mode == "grid_forming"),
                    *(f"generator.{d.name}" for d in self.spec.ders)]
        for element in boundary:
            dss.Circuit.SetActiveElement(element)
            buses = [b.split(".")[0].lower() for b in dss.CktElement.BusNames()]
            nodes = np.asarray(dss.CktElement.NodeOrder()).reshape(len(buses), -1)
            powers = np.asarray(dss.CktElement.Powers())
            flows = (powers[0::2] + 1j * powers[1::2]).reshape(len(buses), -1)
            for bus, term_nodes, term_flows in zip(buses, nodes, flows):
                section = self.section_of.get(bus)
                for node, flow in zip(term_nodes, term_flows):
                    if section is not None and 1 <= node <= 3:
                        out[section, node - 1] -= flow  # Powers: into the element from its bus
        return out

    def _switch(self, element: str, closed: bool) -> None:
        self.dss.Circuit.SetActiveElement(element)
        if closed:
            self.dss.CktElement.Close(1, 0)
        else:
            self.dss.CktElement.Open(1, 0)

    def _solve(self, state: tuple[int, ...]) -> GridResult:
        if len(state) != len(self.breaker_names):
            raise ValueError(f"state has {len(state)} breakers, the feeder has {len(self.breaker_names)}")
        dss = self.dss
        for i, closed in enumerate(state):
            if self._applied[i] != closed:
                self._switch(self._breaker_elements[i], bool(closed))
                self._applied[i] = closed

        # Islands, their reference unit and their PQ share.
        island_of, members, reference = self._energized_islands(state)
        refs = set(reference.values())
        live = np.zeros(self.n_sections + 1, dtype=bool)  # per island label, then False for "no section"
        live[list(members)] = True
        energized = live[np.append(island_of, self.n_sections)]  # per section, then False (index -1)
        for i, d in enumerate(self.spec.ders):
            if self._gfm[i]:
                on = i in refs
                if self._applied_gfm.get(d.name) != on:
                    self._switch(f"line.{d.name}_gfm", on)
                    self._applied_gfm[d.name] = on

        load_island = island_of[self.load_section]
        load_on = energized[self.load_section]
        p_target = np.zeros(len(self.der_names))
        q_target = np.zeros(len(self.der_names))
        for k, ders in members.items():
            in_island = load_on & (load_island == k)
            share = self._shares(ders)
            p_target[ders] = share * self.load_rated_kw[in_island].sum()
            q_target[ders] = share * self.load_rated_kvar[in_island].sum()

        p_out = q_out = np.zeros(len(self.der_names))
        converged = True
        for _ in range(DISPATCH_ROUNDS):
            for i, name in enumerate(self.der_names):
                if i in refs:
                    p, q = 0.0, 0.0
                else:
                    p, q = p_target[i], q_target[i]
                dss.Generators.Name(name)
                dss.Generators.kW(p)
                dss.Generators.kvar(q)
            dss.Solution.SolveNoControl()  # controlmode=off: the control loop has nothing to do
            converged = bool(dss.Solution.Converged())
            p_out, q_out = self._der_outputs(reference)
            if not converged or not np.all(np.isfinite(p_out)):
                converged = False
                break
            done = True
            for k, ders in members.items():
                share = self._shares(ders)
                p_want, q_want = share * p_out[ders].sum(), share * q_out[ders].sum()
                tol = 1e-6 * self.der_kw_cap[ders].sum()
                if np.max(np.abs(p_out[ders] - p_want)) > tol or np.max(np.abs(q_out[ders] - q_want)) > tol:
                    done = False
                p_target[ders], q_target[ders] = p_want, q_want
            if done:
                break
        self._last_solve = (state, self._read(state, converged, load_on, energized, p_out, q_out, reference))
        return self._last_solve[1]

    def _shares(self, ders: list[int]) -> np.ndarray:
        """Each unit's share of its island's output: its kW rating over the island's (equal if all 0)."""
        caps = self.der_kw_cap[ders]
        return caps / caps.sum() if caps.sum() > 0 else np.full(len(ders), 1.0 / len(ders))

    def _der_outputs(self, reference: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
        dss = self.dss
        p, q = np.zeros(len(self.der_names)), np.zeros(len(self.der_names))
        refs = set(reference.values())
        for i, name in enumerate(self.der_names):
            dss.Circuit.SetActiveElement(f"vsource.{name}_gfm" if i in refs else f"generator.{name}")
            n = dss.CktElement.NumConductors()
            powers = np.asarray(dss.CktElement.Powers()[:2 * n])
            p[i], q[i] = -powers[0::2].sum(), -powers[1::2].sum()
        return p, q

    def _der_phase_loading(self, reference: dict[int, int]) -> tuple[np.ndarray, tuple, tuple]:
        """Per DER: its largest phase current over its rated phase current (terminal 1, this solve), and
        its terminal's voltages and currents (flat re/im lists)."""
        dss = self.dss
        refs = set(reference.values())
        amps = np.zeros(len(self.der_names))
        volts, currents = [], []
        for i, name in enumerate(self.der_names):
            dss.Circuit.SetActiveElement(f"vsource.{name}_gfm" if i in refs else f"generator.{name}")
            n = dss.CktElement.NumConductors()
            amps[i] = max(dss.CktElement.CurrentsMagAng()[0:2 * n:2])
            volts.append(tuple(dss.CktElement.Voltages()[:2 * n]))
            currents.append(tuple(dss.CktElement.Currents()[:2 * n]))
        return amps / self.der_rated_amps, tuple(volts), tuple(currents)

    def _loading_pct(self) -> np.ndarray:
        """Per PD element: percent of the rating the limits use (0 where a limit does not apply)."""
        lim = self.spec.limits
        pct_norm = np.asarray(self.dss.PDElements.AllPctNorm(False))
        out = np.zeros_like(pct_norm)
        for mode, mask in ((lim.line_rating, self._line_mask), (lim.transformer_rating, self._xfmr_mask)):
            if mode != "ignore":
                out[mask] = (pct_norm if mode == "normal" else pct_norm * self._emerg_per_norm)[mask]
        return out

    def _read(self, state, converged, load_on, energized, p_out, q_out, reference) -> GridResult:
        dss, lim = self.dss, self.spec.limits
        weighted = float((self.load_rated_kw * self.load_weight)[load_on].sum())
        rated = float(self.load_rated_kw[load_on].sum())
        names = tuple(np.asarray(self.load_names)[load_on].tolist())
        if not converged:
            nan = float("nan")
            return GridResult(state, False, False, ("convergence",), nan, weighted, rated, nan,
                              tuple(p_out), tuple(q_out), (nan,) * len(p_out), nan, nan, nan, nan, names)
        vmag = np.asarray(dss.Circuit.AllBusMagPu())
        on = energized[self._node_section]  # per node (a node outside every section: False)
        v = vmag[on]
        v_min = float(v.min()) if v.size else 1.0
        v_max = float(v.max()) if v.size else 1.0
        losses = dss.Circuit.Losses()[0] / 1000.0
        served = float(p_out.sum() - losses)
        checked = self._line_mask | self._xfmr_mask
        pct = self._loading_pct() if checked.any() else np.zeros(len(self._line_mask))
        line_load = float(pct[self._line_mask].max(initial=0.0))
        xfmr_load = float(pct[self._xfmr_mask].max(initial=0.0))
        phase_loading, phase_volts, phase_amps = self._der_phase_loading(reference)

        violations = []
        if not (np.isfinite(v_min) and np.isfinite(v_max)):
            violations.append("convergence")
        if v_min < lim.voltage_pu[0]:
            violations.append("voltage_low")
        if v_max > lim.voltage_pu[1]:
            violations.append("voltage_high")
        if line_load > 100.0:
            violations.append("line_rating")
        if xfmr_load > 100.0:
            violations.append("transformer_rating")
        tol = 1.0 + lim.der_tolerance
        for i, name in enumerate(self.der_names):
            if p_out[i] > self.der_kw_cap[i] * tol or p_out[i] < -lim.der_tolerance * self.der_kw_cap[i]:
                violations.append(f"der_kw:{name}")
            if lim.der_rating == "total" and math.hypot(p_out[i], q_out[i]) > self.der_kva_cap[i] * tol:
                violations.append(f"der_kva:{name}")
            if lim.der_rating == "per_phase" and phase_loading[i] > tol:
                violations.append(f"der_phase:{name}")
        return GridResult(state, True, not violations, tuple(violations), served, weighted, rated, float(losses),
                          tuple(float(x) for x in p_out), tuple(float(x) for x in q_out),
                          tuple(float(x) for x in phase_loading), v_min, v_max, line_load, xfmr_load, names,
                          phase_volts, phase_amps)

