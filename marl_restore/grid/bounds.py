"""What the optimum's bound MILP (:mod:`marl_restore.optimum.milp.network`) reads of a compiled case:
the sections' shunt kvar and service-transformer core losses, and the series network with each
element's least resistance and reactance, for the loss bound (docs/optimum.md, "Loss bound")."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np

from .dss import series_elements

SECONDARY_COPPER_SLACK = 0.05  # theta of the service transformers' secondary copper bound


def _phase_to_ground(pair) -> bool:
    """A single-phase winding's two conductors: one phase node (1-3) and ground (node 0)."""
    return sorted(pair) in ([0, 1], [0, 2], [0, 3])


class BoundReads:
    """Mixed into :class:`marl_restore.grid.engine.RestorationGrid`: reads its circuit (``dss``,
    ``spec``, ``section_of``, breaker elements) and closes breakers through ``_switch``."""

    def section_shunt_kvar(self) -> np.ndarray:
        """Reactive power each section's shunts (capacitors in service, line charging) inject per phase
        (columns: phases 1-3) at nominal, balanced voltage, kvar; the shunts of an element between two
        sections (a breaker line) count on its bus2 side. Scales with the square of the voltage."""
        dss = self.dss
        out = np.zeros((self.n_sections, 3))
        angle = {1: 0.0, 2: -2 * math.pi / 3, 3: 2 * math.pi / 3}
        elements = [f"line.{n}" for n in dss.Lines.AllNames()] + [f"capacitor.{n}" for n in dss.Capacitors.AllNames()]
        for element in elements:
            dss.Circuit.SetActiveElement(element)
            if not dss.CktElement.Enabled() or any(dss.CktElement.IsOpen(t + 1, 0)
                                                   for t in range(dss.CktElement.NumTerminals())):
                continue
            buses = [b.split(".")[0].lower() for b in dss.CktElement.BusNames()]
            section = self.section_of.get(buses[-1], -1)
            if section < 0:
                continue
            nodes = np.asarray(dss.CktElement.NodeOrder())
            y = np.asarray(dss.CktElement.YPrim())
            y = (y[0::2] + 1j * y[1::2]).reshape(len(nodes), len(nodes))
            kv = np.repeat([self._kv_base(b) for b in buses], len(nodes) // len(buses))
            v = np.array([kv[k] * np.exp(1j * angle[n]) if 1 <= n <= 3 else 0.0 for k, n in enumerate(nodes)])
            s = v * np.conj(y @ v) * 1000.0  # kVA per conductor (kV^2 x S = MVA)
            for n, q in zip(nodes, -s.imag):
                if 1 <= n <= 3:
                    out[section, n - 1] += q
        return out

    def series_network(self) -> tuple[nx.MultiGraph, dict[str, str], set[str]]:
        """What a loss bound needs: (the bus graph of every series element that can carry current in
        this coupling mode: closed elements, breakers, and ties when networked; edge key = element name,
        data ``r_min``/``x_min`` = the least eigenvalue of the element's series resistance / reactance
        matrix in ohms for a line whose conductors are all phases, else 0, ``kv`` = its bus2 base kV
        line-to-neutral; each restoration load's bus; every bus holding a source: DER units, Vsources,
        generators, PV systems, storage)."""
        dss, spec = self.dss, self.spec
        never = {e.lower() for e in spec.outage} | ({e.lower() for e in spec.ties} if spec.coupling != "networked"
                                                   else set())
        switching = set(self._breaker_elements) | {e.lower() for e in spec.ties}
        gfm_lines = {f"line.{d.name}_gfm" for d in spec.ders if d.mode == "grid_forming"}
        for i, closed in enumerate(self._applied):  # every breaker closed: YPrim of a closed element
            if not closed:
                self._switch(self._breaker_elements[i], True)
                self._applied[i] = 1
        dss.Solution.BuildYMatrix(2, True)  # YPrim is stale until the system matrix is rebuilt
        graph = nx.MultiGraph()
        for name, terms, is_open in series_elements(dss):
            if name in gfm_lines or name in never or (is_open and name not in switching):
                continue
            r_min = x_min = 0.0
            nodes = list(dss.CktElement.NodeOrder())
            if name.startswith("line.") and len(terms) == 2 and all(1 <= n <= 3 for n in nodes):
                y = np.asarray(dss.CktElement.YPrim())
                n = len(nodes) // 2
                y = (y[0::2] + 1j * y[1::2]).reshape(2 * n, 2 * n)
                try:
                    z = np.linalg.inv(-y[:n, n:])  # series impedance: the off-diagonal block is -Z^-1
                    r_min = max(float(np.linalg.eigvalsh((z.real + z.real.T) / 2).min()), 0.0)
                    x_min = max(float(np.linalg.eigvalsh((z.imag + z.imag.T) / 2).min()), 0.0)
                except np.linalg.LinAlgError:
                    pass
            kv = self._kv_base(terms[1]) if len(terms) > 1 else 0.0
            conductors, near = len(nodes) // max(len(terms), 1), None
            if name.startswith("transformer.") and (t := self._service_transformer(name)):
                r_min, near, conductors, kv = self._transformer_loss_terms(t)[0], terms[0], 1, t["base"][0]
            for other in terms[1:]:
                graph.add_edge(terms[0], other, key=name, r_min=r_min, x_min=x_min, kv=kv,
                               conductors=conductors, near=near)
        sources = {d.bus.split(".")[0].lower() for d in spec.ders}
        for cls in ("Vsource", "Generator", "PVsystem", "Storage"):
            for name in getattr(dss, f"{cls}s").AllNames():
                if name.lower() == "none":
                    continue
                dss.Circuit.SetActiveElement(f"{cls.lower()}.{name}")
                if dss.CktElement.Enabled():
                    sources.add(dss.CktElement.BusNames()[0].split(".")[0].lower())
        return graph, {n: self._load_bus[n] for n in self.load_names}, sources

    def _service_transformer(self, element: str) -> dict | None:
        """What the loss bound reads of a single-phase transformer whose windings each run from one
        phase node to ground, its windings 2.. on one bus (a service transformer, split-phase or not);
        None for any other. OpenDSS's model (Transformer.pas): a star of winding resistances, the core
        branch (%noloadloss, %imag of kVA at rated voltage) on winding 2's terminal. Leaves the element
        active."""
        dss = self.dss
        dss.Circuit.SetActiveElement(element)
        nodes, buses = list(dss.CktElement.NodeOrder()), [b.split(".")[0].lower() for b in dss.CktElement.BusNames()]
        n = len(buses)
        if (not dss.CktElement.Enabled() or dss.CktElement.NumPhases() != 1 or n < 2 or len(nodes) != 2 * n
                or len(set(buses[1:])) != 1 or not all(_phase_to_ground(nodes[2 * k:2 * k + 2]) for k in range(n))):
            return None
        nll, imag = (float(dss.Properties.Value(k)) for k in ("%noloadloss", "%imag"))
        dss.Transformers.Name(element.split(".", 1)[1])
        kv, kva, pct_r = [], [], []
        for w in range(1, n + 1):
            dss.Transformers.Wdg(w)
            kv.append(dss.Transformers.kV() * dss.Transformers.Tap())
            kva.append(dss.Transformers.kVA())
            pct_r.append(dss.Transformers.R())
        base = [self._kv_base(buses[0]), self._kv_base(buses[1])]
        dss.Circuit.SetActiveElement(element)
        if min(kv) <= 0 or min(kva) <= 0 or min(base) <= 0:  # a bus without a voltage base: no band to read
            return None
        ohms = [r / 100.0 * v * v * 1000.0 / a for r, v, a in zip(pct_r, kv, kva)]
        return {"buses": buses, "ohms": ohms, "kv": kv, "kva": kva[0], "nll": nll, "imag": imag, "base": base}

    def _transformer_loss_terms(self, t: dict) -> tuple[float, float]:
        """(R in ohms referred to winding 1, kW) with copper loss >= R (F / (v_max kV_base1))^2 - kW for
        the kW F its windings 2.. pass on (docs/optimum.md, "Loss bound"). Winding 1 carries F and more
        (R1); windings 2.. carry currents whose sum is >= F / (v_max kV_base2), less winding 2's core
        current eps, so their copper is >= Rh (F / (v_max kV_base2) - eps)^2, Rh their parallel
        resistance, >= (1 - theta) Rh (F / ...)^2 - (1 / theta - 1) Rh eps^2."""
        v_max = self.spec.limits.voltage_pu[1]
        r1, rest = t["ohms"][0], t["ohms"][1:]
        rh = 1.0 / sum(1.0 / r for r in rest) if all(r > 0 for r in rest) else 0.0
        base1, base2 = t["base"]
        eps = math.hypot(t["nll"], t["imag"]) / 100.0 * t["kva"] / t["kv"][1] * v_max * base2 / t["kv"][1]  # A
        theta = SECONDARY_COPPER_SLACK
        return r1 + (1.0 - theta) * rh * (base1 / base2) ** 2, (1.0 / theta - 1.0) * rh * eps ** 2 / 1000.0

    def section_core_losses(self) -> np.ndarray:
        """Per section (rows) what its service transformers draw at least while energized, beyond the
        copper bound: core kW less the copper bound's constant, and magnetizing kvar (columns). The
        core branch on winding 2 draws %noloadloss / %imag of kVA at rated voltage, with the square of
        its voltage, at least ``v_min`` of the bus's base in any accepted state."""
        v_min = self.spec.limits.voltage_pu[0]
        out = np.zeros((self.n_sections, 2))
        never = {e.lower() for e in self.spec.outage}
        for tname in self.dss.Transformers.AllNames():
            element = f"transformer.{tname.lower()}"
            if element in never:
                continue
            t = self._service_transformer(element)
            if t is None:
                continue
            section = self.section_of.get(t["buses"][1], -1)
            if section < 0:
                continue
            factor = t["kva"] * (v_min * t["base"][1] / t["kv"][1]) ** 2 / 100.0
            out[section] += (t["nll"] * factor - self._transformer_loss_terms(t)[1], t["imag"] * factor)
        return out

    def _kv_base(self, bus: str) -> float:
        self.dss.Circuit.SetActiveBus(bus)
        return self.dss.Bus.kVBase()
