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
import math
import os
import threading
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import numpy as np
import opendssdirect
from networkx.utils import UnionFind

from .feeders import ensure_feeder, feeder_root
from .spec import FeederSpec, SpecError, load_spec

_CWD_LOCK = threading.Lock()  # OpenDSS `compile` moves the process-wide cwd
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


def _violation(limit: str, *, element: str | None = None, der: str | None = None, phase: int | None = None,
               value: float | None = None, limit_value: float | None = None, section: int | None = None) -> dict:
    plain = (lambda x: None if x is None else x.item() if hasattr(x, "item") else x)
    return {"limit": limit, "element": element, "der": der, "phase": plain(phase), "value": plain(value),
            "limit_value": plain(limit_value), "section": plain(section)}


class RestorationGrid:
    """A feeder spec compiled into its own OpenDSS engine (engines cannot be pickled or shared)."""

    def __init__(self, spec: FeederSpec | str | Path, *, feeders_root: str | None = None,
                 verify_feeders: bool = True, coupling: str | None = None, der_rating: str | None = None,
                 weights: str = "spec", cache_size: int = 1 << 16, budget_screen: bool = True):
        """``coupling``, ``der_rating``: override the spec's (None keeps it); ``weights``: ``spec`` (the
        spec's load priorities) or ``uniform`` (every load weighs 1). ``cache_size=0`` turns every cache
        off (each call solves); ``budget_screen=False`` makes every feasibility check a power flow
        (``within_budget`` always True): both for benchmarks."""
        spec = (spec if isinstance(spec, FeederSpec) else load_spec(spec)).with_weights(weights)
        self.budget_screen = bool(budget_screen)
        spec = spec.with_coupling(coupling) if coupling else spec
        self.spec = spec.with_der_rating(der_rating) if der_rating else spec
        folder = ensure_feeder(self.spec.feeder_dir, feeders_root, verify_files=verify_feeders)
        self.dss = opendssdirect.NewContext()
        self._compile(folder.parent / self.spec.master)
        if self.spec.bus_coords:
            coords = folder.parent / self.spec.bus_coords
            if not coords.is_file():
                raise self._error("bus_coords", f"file not found: {coords}")
            self._cmd(f'buscoords "{coords}"')
        self._build()
        self._applied = [None] * len(self.breaker_names)
        self._applied_gfm: dict[str, bool] = {}
        # Two cache levels: breaker state -> result, and the solve per electrically distinct state.
        self._solve_cached = functools.lru_cache(maxsize=cache_size)(self._solve)
        self._evaluate_cached = functools.lru_cache(maxsize=cache_size)(self._evaluate)
        self._feasible_cached = functools.lru_cache(maxsize=cache_size)(self._feasible)
        self._budget_cached = functools.lru_cache(maxsize=cache_size)(lambda s: not self.over_budget(s))
        self.reset()

    # ------------------------------------------------------------------ build
    def _cmd(self, command: str) -> str:
        return self.dss.Text.Command(command) or ""

    def _error(self, key: str, message: str) -> SpecError:
        return SpecError(f"{self.spec.source}: {key}: {message}")

    def _compile(self, master: Path) -> None:
        if not master.is_file():
            raise self._error("master", f"file not found: {master}")
        with _CWD_LOCK:
            cwd = os.getcwd()
            try:
                self._cmd(f'compile "{master}"')
            finally:
                os.chdir(cwd)
        self._cmd("set maxiterations=100")
        self._cmd("solve")  # base case: regulator taps settle, voltage bases known

    def _element_exists(self, name: str) -> bool:
        return self.dss.Circuit.SetActiveElement(name) >= 0

    def _bus_nodes(self, element: str) -> tuple[str, list[int]]:
        self.dss.Circuit.SetActiveElement(element)
        bus = self.dss.CktElement.BusNames()[0].split(".")[0].lower()
        nodes = self.dss.CktElement.NodeOrder()[:self.dss.CktElement.NumConductors()]
        return bus, sorted({n for n in nodes if n > 0})

    def _build(self) -> None:
        spec, dss = self.spec, self.dss
        buses = set(dss.Circuit.AllBusNames())
        loads = set(dss.Loads.AllNames())
        lines = set(dss.Lines.AllNames())
        for i, el in enumerate(spec.outage):
            if not self._element_exists(el):
                raise self._error(f"outage[{i}]", f"unknown element '{el}'")
        for i, el in enumerate(spec.ties):
            if not self._element_exists(el):
                raise self._error(f"coupling.ties[{i}]", f"unknown element '{el}'")
        for d in spec.ders:
            if d.bus.split(".")[0] not in buses:
                raise self._error(f"ders.{d.name}.bus", f"unknown bus '{d.bus}'")
        for b in spec.breakers:
            if b.line and b.line.removeprefix("line.") not in lines:
                raise self._error(f"breakers.{b.name}.line", f"unknown line '{b.line}'")
            for ld in b.loads:
                if ld.name not in loads:
                    raise self._error(f"breakers.{b.name}.loads", f"unknown load '{ld.name}'")

        # Rated-kW overrides scale kW and kvar together.
        for b in spec.breakers:
            for ld in b.loads:
                if ld.kw is not None:
                    dss.Loads.Name(ld.name)
                    kw, kvar = dss.Loads.kW(), dss.Loads.kvar()
                    if kw > 0:
                        dss.Loads.kW(ld.kw)
                        dss.Loads.kvar(kvar * ld.kw / kw)

        # Breakers: an existing line, or a new ideal switch between the loads' bus and the loads.
        self.breaker_names = [b.name for b in spec.breakers]
        self.post_outage_state = (0,) * len(self.breaker_names)
        self._breaker_elements = []
        for b in spec.breakers:
            if b.line:
                self._breaker_elements.append("line." + b.line.removeprefix("line."))
                continue
            bus_of = {}
            nodes = set()
            for ld in b.loads:
                bus, ld_nodes = self._bus_nodes(f"load.{ld.name}")
                bus_of[ld.name] = bus
                nodes.update(ld_nodes)
            if len(set(bus_of.values())) != 1:
                raise self._error(f"breakers.{b.name}.loads", "a new switch needs all its loads on one bus, got "
                                  + ", ".join(sorted(set(bus_of.values()))))
            bus = next(iter(bus_of.values()))
            ph = ".".join(str(n) for n in sorted(nodes))
            self._cmd(f"new line.{b.name} phases={len(nodes)} bus1={bus}.{ph} bus2={b.name}_load.{ph} "
                      "switch=yes normamps=100000 emergamps=100000")
            for ld in b.loads:
                dss.Circuit.SetActiveElement(f"load.{ld.name}")
                old = dss.CktElement.BusNames()[0]
                suffix = old[len(old.split(".")[0]):]
                self._cmd(f"load.{ld.name}.bus1={b.name}_load{suffix}")
            self._breaker_elements.append(f"line.{b.name}")

        # DERs: every unit is a PQ generator; grid-forming units also get a Vsource behind a switch.
        self.der_names = [d.name for d in spec.ders]
        rated_amps, der_nodes = [], []
        for d in spec.ders:
            bus = d.bus.split(".")[0]
            dss.Circuit.SetActiveBus(bus)
            kv_ln = dss.Bus.kVBase()
            rated_amps.append(d.kva / d.phases / kv_ln if kv_ln > 0 else math.inf)
            avail = [n for n in dss.Bus.Nodes() if n > 0]
            nodes = [int(n) for n in d.bus.split(".")[1:]] or sorted(avail)[:d.phases]
            if len(nodes) < d.phases or not set(nodes) <= set(avail):
                raise self._error(f"ders.{d.name}.phases", f"bus '{bus}' has nodes {sorted(avail)}, "
                                  f"not {d.phases} phases")
            ph = ".".join(map(str, nodes))
            der_nodes.append(nodes[:d.phases])
            kv = kv_ln * math.sqrt(3) if d.phases > 1 else kv_ln
            self._cmd(f"new generator.{d.name} bus1={bus}.{ph} phases={d.phases} kv={kv:.6f} kw=0 kvar=0 "
                      "model=1 vminpu=0.5 vmaxpu=1.5")
            if d.mode == "grid_forming":
                self._cmd(f"new vsource.{d.name}_gfm bus1={d.name}_gfm.{ph} phases=3 basekv={kv:.6f} pu=1.0 "
                          "r1=0.0001 x1=0.0001 r0=0.0001 x0=0.0001")
                self._cmd(f"new line.{d.name}_gfm phases=3 bus1={d.name}_gfm.{ph} bus2={bus}.{ph} switch=yes "
                          "normamps=100000 emergamps=100000")

        # Voltage bases while the substation still feeds the circuit, then the outage.
        self._cmd("calcvoltagebases")
        for el in spec.outage:
            self._cmd(f"open {el} term=1")
        self._cmd("vsource.source.enabled=false")
        self._cmd("set controlmode=off")
        self._set_controls()
        for el in spec.ties:
            self._cmd(f"{'close' if spec.coupling == 'networked' else 'open'} {el} term=1")
        for b in self._breaker_elements:
            self._cmd(f"open {b} term=1")
        for d in spec.ders:
            if d.mode == "grid_forming":
                self._cmd(f"open line.{d.name}_gfm term=1")

        self.der_rated_amps = np.array(rated_amps)  # per phase, at nominal voltage
        self.der_nodes = der_nodes  # the bus nodes (phases) each DER connects to
        self._build_sections()

    def _set_controls(self) -> None:
        """Regulator taps and capacitor states for the restoration (controllers stay off)."""
        dss, controls = self.dss, self.spec.controls
        if controls.regulator_taps == "neutral":
            for name in dss.RegControls.AllNames():
                dss.RegControls.Name(name)
                dss.Transformers.Name(dss.RegControls.Transformer())
                dss.Transformers.Wdg(dss.RegControls.Winding())
                dss.Transformers.Tap(1.0)
        if controls.capacitors != "base_case":
            for name in dss.Capacitors.AllNames():
                dss.Capacitors.Name(name)
                if controls.capacitors == "open":
                    dss.Capacitors.Open()
                else:
                    dss.Capacitors.Close()

    def _build_sections(self) -> None:
        """Sections: buses joined by elements that never switch; breakers and ties join sections."""
        dss, spec = self.dss, self.spec
        switching = set(self._breaker_elements) | {e.lower() for e in spec.outage} | {e.lower() for e in spec.ties}
        gfm_lines = {f"line.{d.name}_gfm" for d in spec.ders if d.mode == "grid_forming"}
        graph = nx.Graph()
        graph.add_nodes_from(dss.Circuit.AllBusNames())
        self.graph = nx.Graph()  # full bus graph with element names, for maps and the MILP
        for name in dss.PDElements.AllNames():
            dss.Circuit.SetActiveElement(name)
            name = name.lower()
            if not dss.CktElement.Enabled() or name in gfm_lines:
                continue
            terms = [b.split(".")[0].lower() for b in dss.CktElement.BusNames()]
            if len(terms) < 2 or dss.PDElements.IsShunt():
                continue
            for other in terms[1:]:
                self.graph.add_edge(terms[0], other, element=name)
            is_open = any(dss.CktElement.IsOpen(t + 1, 0) for t in range(len(terms)))
            if name in switching or is_open:
                continue
            for other in terms[1:]:
                graph.add_edge(terms[0], other)
        section_of = {}
        for idx, comp in enumerate(nx.connected_components(graph)):
            for bus in comp:
                section_of[bus] = idx
        self.section_of = section_of
        self.n_sections = idx + 1

        def ends(element: str) -> tuple[int, int]:
            dss.Circuit.SetActiveElement(element)
            a, b = (x.split(".")[0].lower() for x in dss.CktElement.BusNames()[:2])
            return section_of[a], section_of[b]

        self._breaker_ends = [ends(e) for e in self._breaker_elements]
        all_tie_ends = [ends(e) for e in spec.ties]
        self._tie_ends = all_tie_ends if spec.coupling == "networked" else []

        # DERs
        self.der_section = [section_of[d.bus.split(".")[0]] for d in spec.ders]
        self.der_kw_cap = np.array([d.kw for d in spec.ders])
        self.der_kva_cap = np.array([d.kva for d in spec.ders])
        self._gfm = [d.mode == "grid_forming" for d in spec.ders]
        self.bus_coords = {}  # bus -> (x, y) from the feeder's BusCoords, for maps
        for bus in dss.Circuit.AllBusNames():
            dss.Circuit.SetActiveBus(bus)
            if dss.Bus.Coorddefined():
                self.bus_coords[bus.lower()] = (dss.Bus.X(), dss.Bus.Y())
        live = self._live_sections(self._breaker_ends + all_tie_ends)
        self._disable_dead_sections(live)
        self._build_loads(section_of)

        # Vectorised reads: node -> section, PD element kinds.
        gfm_buses = {f"{d.name}_gfm" for d in spec.ders}
        self._cmd("makebuslist")  # the bus list is rebuilt (reordered) after elements are added
        nodes = dss.Circuit.AllNodeNames()
        self._node_section = np.array([
            -1 if n.split(".")[0] in gfm_buses else section_of.get(n.split(".")[0], -1) for n in nodes])
        self._node_names = [n.lower() for n in nodes]
        pd_names = [n.lower() for n in dss.PDElements.AllNames()]
        self._pd_names = pd_names
        self._pd_section = np.array([self._element_section(n) for n in pd_names], dtype=np.int64)
        ideal = set(self._breaker_elements) - {f"line.{b.line.removeprefix('line.')}" for b in spec.breakers if b.line}
        ideal |= gfm_lines
        self._line_mask = np.array([n.startswith("line.") and n not in ideal for n in pd_names])
        self._xfmr_mask = np.array([n.startswith("transformer.") for n in pd_names])
        emerg_per_norm = []  # % of emergency rating = % of normal x normal / emergency amps (one read)
        for name in pd_names:
            dss.Circuit.SetActiveElement(name)
            emerg = dss.CktElement.EmergAmps()
            emerg_per_norm.append(dss.CktElement.NormalAmps() / emerg if emerg > 0 else 0.0)
        self._emerg_per_norm = np.array(emerg_per_norm)

        # Microgrid bookkeeping for agents.
        index = {n: i for i, n in enumerate(self.breaker_names)}
        self.microgrid_names = [mg.name for mg in spec.microgrids]
        self.microgrid_breakers = [[index[b.name] for b in mg.breakers] for mg in spec.microgrids]

    def _element_section(self, element: str) -> int:
        """Section of an element's first terminal (-1 outside every section)."""
        self.dss.Circuit.SetActiveElement(element)
        return self.section_of.get(self.dss.CktElement.BusNames()[0].split(".")[0].lower(), -1)

    def _build_loads(self, section_of: dict[str, int]) -> None:
        """The restoration's loads: every load behind a breaker (explicit, or every load in the section
        behind a line breaker, bus2 side) and every load on a microgrid core (energized with every
        breaker open: always on). Loads no DER can reach are disabled."""
        dss, spec = self.dss, self.spec
        load_bus = {}
        for name in dss.Loads.AllNames():
            dss.Circuit.SetActiveElement(f"load.{name}")
            load_bus[name] = dss.CktElement.BusNames()[0].split(".")[0].lower()
        weights = {}
        self.breaker_loads: list[list[str]] = []
        for b, (_, behind) in zip(spec.breakers, self._breaker_ends):
            names = [ld.name for ld in b.loads] or sorted(n for n, bus in load_bus.items() if section_of[bus] == behind)
            self.breaker_loads.append(names)
            weights.update({n: b.weight for n in names}, **{ld.name: ld.weight for ld in b.loads})
        controlled = [n for names in self.breaker_loads for n in names]
        if len(set(controlled)) != len(controlled):
            dup = sorted({n for n in controlled if controlled.count(n) > 1})[0]
            raise self._error("breakers", f"load '{dup}' sits behind more than one breaker")
        island_of, members, _ = self._energized_islands(self.post_outage_state)
        core = set(np.flatnonzero(np.isin(island_of, list(members))).tolist())
        always_on = sorted(n for n, bus in load_bus.items() if section_of[bus] in core and n not in set(controlled))
        self.load_names = controlled + always_on
        self.load_always_on = np.array([False] * len(controlled) + [True] * len(always_on))
        self.load_section = np.array([section_of[load_bus[n]] for n in self.load_names], dtype=np.int64)
        rated, kvar = [], []
        for n in self.load_names:
            dss.Loads.Name(n)
            rated.append(dss.Loads.kW())
            kvar.append(dss.Loads.kvar())
        self.load_rated_kw = np.array(rated)
        self.load_rated_kvar = np.array(kvar)
        self.load_weight = np.array([weights.get(n, 1.0) for n in self.load_names])
        for name in set(load_bus) - set(self.load_names):
            self._cmd(f"load.{name}.enabled=false")
        if spec.load_model == "constant_power":
            # Rated power down to 0.5 pu (OpenDSS's default switches to constant Z below 0.95 pu), so
            # within any voltage band a feasible state draws exactly its rated load.
            for name in self.load_names:
                self._cmd(f"load.{name}.model=1")
                self._cmd(f"load.{name}.vminpu=0.5")

    def _live_sections(self, links: list[tuple[int, int]]) -> set[int]:
        """Sections some DER can reach in some breaker and tie state."""
        uf = UnionFind(range(self.n_sections))
        for a, b in links:
            uf.union(a, b)
        live_roots = {uf[s] for s in self.der_section}
        return {s for s in range(self.n_sections) if uf[s] in live_roots}

    def _disable_dead_sections(self, live: set[int]) -> None:
        """Take out of the solve every element no DER can ever reach (any breaker or tie state).

        Such parts only ever carry zero voltage; on IEEE8500 they are half the nodes, and the
        solve time after a breaker operation scales with the node count.
        """
        dss = self.dss
        dead = []
        for name in dss.Circuit.AllElementNames():
            if name.lower().startswith(("vsource.", "load.")):
                continue
            dss.Circuit.SetActiveElement(name)
            sections = {self.section_of.get(b.split(".")[0].lower()) for b in dss.CktElement.BusNames()} - {None}
            if sections and not sections & live and dss.CktElement.Enabled():
                dead.append(name)
        for name in dead:
            self._cmd(f"{name}.enabled=false")

    # ------------------------------------------------------------------ facts
    @property
    def breaker_elements(self) -> list[str]:
        """OpenDSS element of each breaker (``line.<name>``), in breaker order."""
        return list(self._breaker_elements)

    @property
    def breaker_sections(self) -> list[tuple[int, int]]:
        """(bus1-side section, bus2-side section) of each breaker."""
        return list(self._breaker_ends)

    @property
    def tie_sections(self) -> list[tuple[int, int]]:
        """Sections joined by the ties that are closed in this coupling mode (none when isolated)."""
        return list(self._tie_ends)

    @property
    def der_grid_forming(self) -> list[bool]:
        return list(self._gfm)

    @property
    def available_kw(self) -> float:
        return float(self.der_kw_cap.sum())

    @property
    def controllable_kw(self) -> float:
        """Rated kW behind breakers (the paper's sum of P_ij)."""
        return float(self.load_rated_kw[~self.load_always_on].sum())

    @property
    def controllable_weighted(self) -> float:
        return float((self.load_rated_kw * self.load_weight)[~self.load_always_on].sum())

    @property
    def total_weighted(self) -> float:
        """Weighted load of every load in the restoration (controllable and always on)."""
        return float((self.load_rated_kw * self.load_weight).sum())

    @property
    def always_on_kw(self) -> float:
        """Rated kW on microgrid cores: energized from the first step, behind no breaker."""
        return float(self.load_rated_kw[self.load_always_on].sum())

    def islands(self, state) -> list[set[int]]:
        """The sections of each electrical island (closed breakers and the coupling's ties join them)."""
        groups: dict[int, set[int]] = {}
        for section, label in enumerate(self._island_labels(state).tolist()):
            groups.setdefault(label, set()).add(section)
        return list(groups.values())

    def _island_labels(self, state) -> np.ndarray:
        """Island label (its smallest section) per section: a small union-find, called per mask entry."""
        parent = list(range(self.n_sections))

        def find(x: int) -> int:
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        links = [ends for ends, closed in zip(self._breaker_ends, state) if closed] + self._tie_ends
        for a, b in links:
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
        return np.array([find(x) for x in range(self.n_sections)], dtype=np.int64)

    def _energized_islands(self, state) -> tuple[np.ndarray, dict[int, list[int]], dict[int, int]]:
        """Island label per section; per island with a grid-forming DER, its DERs and reference unit
        (the largest grid-forming one). Islands without one stay dead."""
        island_of = self._island_labels(state)
        members, reference = {}, {}
        for i, k in enumerate(island_of[self.der_section].tolist()):
            members.setdefault(k, []).append(i)
        for k in list(members):
            gfm = [i for i in members[k] if self._gfm[i]]
            if gfm:
                reference[k] = max(gfm, key=lambda i: (self.der_kva_cap[i], -i))
            else:
                del members[k]
        return island_of, members, reference

    def energized_sections(self, state) -> set[int]:
        """Sections in an island with a grid-forming DER."""
        island_of, members, _ = self._energized_islands(state)
        return set(np.flatnonzero(np.isin(island_of, list(members))).tolist())

    def canonical(self, state) -> tuple[int, ...]:
        """The same power flow with every closed breaker outside an energized island shown open.

        A breaker between two dead sections carries nothing; states that differ only there share
        one solve (most flips far from the energized region are such no-ops).
        """
        state = tuple(int(s) for s in state)
        island_of, members, _ = self._energized_islands(state)
        return tuple(int(s and island_of[a] in members) for s, (a, _) in zip(state, self._breaker_ends))

    def over_budget(self, state) -> bool:
        """Exact screen without a power flow: some island's rated load exceeds its DERs' kW.

        With constant-power loads a feasible state serves its rated load, and losses are positive,
        so such a state always violates a DER's kW capacity.
        """
        if self.spec.load_model != "constant_power":
            return False
        island_of, members, _ = self._energized_islands(state)
        if not members:
            return False
        load = np.bincount(island_of[self.load_section], weights=self.load_rated_kw, minlength=self.n_sections)
        cap = np.bincount(island_of[self.der_section], weights=self.der_kw_cap, minlength=self.n_sections)
        live = list(members)
        return bool(np.any(load[live] > cap[live] * (1.0 + self.spec.limits.der_tolerance)))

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

    def explain(self, state) -> list[dict]:
        """Every violated limit of ``state``, named, from a fresh solve: dicts with ``limit`` (a kind as
        in ``GridResult.violations``), ``element`` (node, line or transformer), ``der``, ``phase``,
        ``value``, ``limit_value`` and ``section``; empty when the state is feasible."""
        state = tuple(int(s) for s in state)
        result = self.evaluate_fresh(state)  # the engine now holds this state's solution
        if not result.converged:
            return [_violation("convergence")]
        dss, lim = self.dss, self.spec.limits
        island_of, members, reference = self._energized_islands(state)
        energized = np.isin(self._node_section, np.flatnonzero(np.isin(island_of, list(members))))
        vmag = np.asarray(dss.Circuit.AllBusMagPu())
        out = []
        for kind, bad, bound in (("voltage_low", vmag < lim.voltage_pu[0], lim.voltage_pu[0]),
                                 ("voltage_high", vmag > lim.voltage_pu[1], lim.voltage_pu[1])):
            out += [_violation(kind, element=self._node_names[n], value=vmag[n], limit_value=bound,
                               section=self._node_section[n]) for n in np.flatnonzero(energized & bad)]
        pct = self._loading_pct()
        for n in np.flatnonzero(pct > 100.0):
            kind = "line_rating" if self._line_mask[n] else "transformer_rating"
            out.append(_violation(kind, element=self._pd_names[n], value=pct[n], limit_value=100.0,
                                  section=self._pd_section[n]))
        tol = 1.0 + lim.der_tolerance
        refs = set(reference.values())
        for i, name in enumerate(self.der_names):
            section = self.der_section[i]
            if result.der_kw[i] > self.der_kw_cap[i] * tol:
                out.append(_violation(f"der_kw:{name}", der=name, value=result.der_kw[i],
                                      limit_value=self.der_kw_cap[i], section=section))
            kva = math.hypot(result.der_kw[i], result.der_kvar[i])
            if lim.der_rating == "total" and kva > self.der_kva_cap[i] * tol:
                out.append(_violation(f"der_kva:{name}", der=name, value=kva, limit_value=self.der_kva_cap[i],
                                      section=section))
            if lim.der_rating == "per_phase":
                dss.Circuit.SetActiveElement(f"vsource.{name}_gfm" if i in refs else f"generator.{name}")
                amps = dss.CktElement.CurrentsMagAng()[0:2 * len(self.der_nodes[i]):2]
                out += [_violation(f"der_phase:{name}", der=name, phase=phase, value=a,
                                   limit_value=self.der_rated_amps[i], section=section)
                        for phase, a in zip(self.der_nodes[i], amps) if a > self.der_rated_amps[i] * tol]
        return out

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
        energized_sections = set(np.flatnonzero(np.isin(island_of, list(members))).tolist())
        for i, d in enumerate(self.spec.ders):
            if self._gfm[i]:
                on = i in reference.values()
                if self._applied_gfm.get(d.name) != on:
                    self._switch(f"line.{d.name}_gfm", on)
                    self._applied_gfm[d.name] = on

        load_island = island_of[self.load_section]
        load_on = np.isin(load_island, list(members))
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
                if i in reference.values():
                    p, q = 0.0, 0.0
                else:
                    p, q = p_target[i], q_target[i]
                dss.Generators.Name(name)
                dss.Generators.kW(p)
                dss.Generators.kvar(q)
            dss.Solution.Solve()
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
        return self._read(state, converged, load_on, energized_sections, p_out, q_out, reference)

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

    def _der_phase_loading(self, reference: dict[int, int]) -> np.ndarray:
        """Per DER: its largest phase current over its rated phase current (terminal 1, this solve)."""
        dss = self.dss
        refs = set(reference.values())
        amps = np.zeros(len(self.der_names))
        for i, name in enumerate(self.der_names):
            dss.Circuit.SetActiveElement(f"vsource.{name}_gfm" if i in refs else f"generator.{name}")
            n = dss.CktElement.NumConductors()
            amps[i] = max(dss.CktElement.CurrentsMagAng()[0:2 * n:2])
        return amps / self.der_rated_amps

    def _loading_pct(self) -> np.ndarray:
        """Per PD element: percent of the rating the limits use (0 where a limit does not apply)."""
        lim = self.spec.limits
        pct_norm = np.asarray(self.dss.PDElements.AllPctNorm(False))
        out = np.zeros_like(pct_norm)
        for mode, mask in ((lim.line_rating, self._line_mask), (lim.transformer_rating, self._xfmr_mask)):
            if mode != "ignore":
                out[mask] = (pct_norm if mode == "normal" else pct_norm * self._emerg_per_norm)[mask]
        return out

    def _read(self, state, converged, load_on, energized_sections, p_out, q_out, reference) -> GridResult:
        dss, lim = self.dss, self.spec.limits
        weighted = float((self.load_rated_kw * self.load_weight)[load_on].sum())
        rated = float(self.load_rated_kw[load_on].sum())
        names = tuple(np.asarray(self.load_names)[load_on].tolist())
        if not converged:
            nan = float("nan")
            return GridResult(state, False, False, ("convergence",), nan, weighted, rated, nan,
                              tuple(p_out), tuple(q_out), (nan,) * len(p_out), nan, nan, nan, nan, names)
        vmag = np.asarray(dss.Circuit.AllBusMagPu())
        on = np.isin(self._node_section, list(energized_sections))
        v = vmag[on]
        v_min = float(v.min()) if v.size else 1.0
        v_max = float(v.max()) if v.size else 1.0
        losses = dss.Circuit.Losses()[0] / 1000.0
        served = float(p_out.sum() - losses)
        checked = self._line_mask | self._xfmr_mask
        pct = self._loading_pct() if checked.any() else np.zeros(len(self._line_mask))
        line_load = float(pct[self._line_mask].max(initial=0.0))
        xfmr_load = float(pct[self._xfmr_mask].max(initial=0.0))
        phase_loading = self._der_phase_loading(reference)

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
                          tuple(float(x) for x in phase_loading), v_min, v_max, line_load, xfmr_load, names)
