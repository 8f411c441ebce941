"""A feeder spec compiled into an OpenDSS circuit for restoration: names checked, rated-kW overrides,
breakers (existing lines or new ideal switches) and DERs (a PQ generator each, plus a Vsource behind
a switch for grid-forming units) inserted, the outage opened, controls fixed; then the static facts
the rest of the grid layer reads: sections, loads, DER ratings, element kinds.
"""

from __future__ import annotations

import math
from pathlib import Path

import networkx as nx
import numpy as np
from networkx.utils import UnionFind

from .dss import compile_master, new_context, series_elements
from .feeders import ensure_feeder
from .spec import FeederSpec, SpecError
from .topology import Topology

SOURCE_PU = 1.0  # a grid-forming Vsource's EMF, pu of its bus base
SOURCE_OHMS = 0.0001  # its r1 = x1 = r0 = x0


class Circuit(Topology):
    """One OpenDSS context holding a restoration case (contexts cannot be pickled or shared)."""

    def __init__(self, spec: FeederSpec, feeders_root: str | None = None, verify_feeders: bool = True):
        self.spec = spec
        folder = ensure_feeder(spec.feeder_dir, feeders_root, verify_files=verify_feeders)
        self.feeder_root = folder.parent
        self.dss = new_context()
        self._compile(folder.parent / spec.master)
        if spec.bus_coords:
            coords = folder.parent / spec.bus_coords
            if not coords.is_file():
                raise self._error("bus_coords", f"file not found: {coords}")
            self._cmd(f'buscoords "{coords}"')
        self._build()

    def _cmd(self, command: str) -> str:
        return self.dss.Text.Command(command) or ""

    def _error(self, key: str, message: str) -> SpecError:
        return SpecError(f"{self.spec.source}: {key}: {message}")

    def _compile(self, master: Path) -> None:
        if not master.is_file():
            raise self._error("master", f"file not found: {master}")
        compile_master(self.dss, master)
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
        """Check the spec against the feeder, insert breakers and DERs, apply the outage, build sections."""
        self._check_references()
        self._apply_kw_overrides()
        self._insert_breakers()
        self._insert_ders()
        self._apply_outage()
        self._build_sections()

    def _check_references(self) -> None:
        """Every element, bus, line and load the spec names exists in the feeder."""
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
            if not b.line and b.name in lines:
                raise self._error(f"breakers.{b.name}.name", f"a new switch may not take the name of the existing "
                                  f"line '{b.name}' (it would redefine it)")
            for ld in b.loads:
                if ld.name not in loads:
                    raise self._error(f"breakers.{b.name}.loads", f"unknown load '{ld.name}'")

    def _apply_kw_overrides(self) -> None:
        """Rated-kW overrides scale kW and kvar together."""
        dss = self.dss
        for b in self.spec.breakers:
            for ld in b.loads:
                if ld.kw is not None:
                    dss.Loads.Name(ld.name)
                    kw, kvar = dss.Loads.kW(), dss.Loads.kvar()
                    if kw > 0:
                        dss.Loads.kW(ld.kw)
                        dss.Loads.kvar(kvar * ld.kw / kw)

    def _insert_breakers(self) -> None:
        """Breakers: an existing line, or a new ideal switch between the loads' bus and the loads."""
        spec, dss = self.spec, self.dss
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

    def _insert_ders(self) -> None:
        """DERs: every unit is a PQ generator; grid-forming units also get a Vsource behind a switch."""
        spec, dss = self.spec, self.dss
        self.der_names = [d.name for d in spec.ders]
        rated_amps, der_nodes, source_kv = [], [], []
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
            source_kv.append(SOURCE_PU * kv_ln if d.mode == "grid_forming" else math.nan)
            if d.mode == "grid_forming":
                z = f"r1={SOURCE_OHMS} x1={SOURCE_OHMS} r0={SOURCE_OHMS} x0={SOURCE_OHMS}"
                self._cmd(f"new vsource.{d.name}_gfm bus1={d.name}_gfm.{ph} phases=3 basekv={kv:.6f} "
                          f"pu={SOURCE_PU} {z}")
                self._cmd(f"new line.{d.name}_gfm phases=3 bus1={d.name}_gfm.{ph} bus2={bus}.{ph} switch=yes "
                          "normamps=100000 emergamps=100000")
        self.der_rated_amps = np.array(rated_amps)  # per phase, at nominal voltage
        # grid-forming units: the Vsource's EMF per phase (kV line-to-neutral; nan for PQ units) and the
        # magnitude of its per-phase series impedance (ohm; equal sequence impedances: no mutual part)
        self.der_source_kv = np.array(source_kv)
        self.source_impedance_ohms = math.hypot(SOURCE_OHMS, SOURCE_OHMS)
        self.der_nodes = der_nodes  # the bus nodes (phases) each DER connects to

    def _apply_outage(self) -> None:
        """Voltage bases while the substation still feeds the circuit, then the outage, all switches open."""
        spec = self.spec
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
        """Sections (buses joined by elements that never switch; breakers and ties join sections), then
        the DER, load and microgrid facts over them."""
        spec = self.spec
        gfm_lines = {f"line.{d.name}_gfm" for d in spec.ders if d.mode == "grid_forming"}
        self._label_sections(gfm_lines)
        all_tie_ends = self._link_ends()
        self._record_ders()
        self._read_bus_coords()
        self._disable_dead_sections(self._live_sections(self._breaker_ends + all_tie_ends))
        self._build_loads(self.section_of)
        self._index_reads(gfm_lines)
        index = {n: i for i, n in enumerate(self.breaker_names)}  # microgrid bookkeeping for agents
        self.microgrid_names = [mg.name for mg in spec.microgrids]
        self.microgrid_breakers = [[index[b.name] for b in mg.breakers] for mg in spec.microgrids]

    def _label_sections(self, gfm_lines: set[str]) -> None:
        """``section_of`` each bus, ``n_sections``, and ``graph``: the full bus graph with element names
        (for maps and the MILP)."""
        dss, spec = self.dss, self.spec
        switching = set(self._breaker_elements) | {e.lower() for e in spec.outage} | {e.lower() for e in spec.ties}
        graph = nx.Graph()
        graph.add_nodes_from(dss.Circuit.AllBusNames())
        self.graph = nx.Graph()
        for name, terms, is_open in series_elements(dss):
            if name in gfm_lines:
                continue
            for other in terms[1:]:
                self.graph.add_edge(terms[0], other, element=name)
                if name not in switching and not is_open:
                    graph.add_edge(terms[0], other)
        section_of = {}
        for idx, comp in enumerate(nx.connected_components(graph)):
            for bus in comp:
                section_of[bus] = idx
        self.section_of = section_of
        self.n_sections = idx + 1

    def _link_ends(self) -> list[tuple[int, int]]:
        """The sections each breaker joins, and those of the ties closed in this coupling mode; returns
        every tie's (closed or not)."""
        dss, section_of = self.dss, self.section_of

        def ends(element: str) -> tuple[int, int]:
            dss.Circuit.SetActiveElement(element)
            a, b = (x.split(".")[0].lower() for x in dss.CktElement.BusNames()[:2])
            return section_of[a], section_of[b]

        self._breaker_ends = [ends(e) for e in self._breaker_elements]
        self._breaker_end_array = np.array(self._breaker_ends, dtype=np.int64).reshape(-1, 2)
        all_tie_ends = [ends(e) for e in self.spec.ties]
        self._tie_ends = all_tie_ends if self.spec.coupling == "networked" else []
        return all_tie_ends

    def _record_ders(self) -> None:
        spec = self.spec
        self.der_section = [self.section_of[d.bus.split(".")[0]] for d in spec.ders]
        self.base_der_kw = np.array([d.kw for d in spec.ders])
        self.der_kw_cap = self.base_der_kw.copy()  # what a scenario's DERs can give (available kW)
        self.der_kva_cap = np.array([d.kva for d in spec.ders])
        self._gfm = [d.mode == "grid_forming" for d in spec.ders]

    def _read_bus_coords(self) -> None:
        dss = self.dss
        self.bus_coords = {}  # bus -> (x, y) from the feeder's BusCoords, for maps
        for bus in dss.Circuit.AllBusNames():
            dss.Circuit.SetActiveBus(bus)
            if dss.Bus.Coorddefined():
                self.bus_coords[bus.lower()] = (dss.Bus.X(), dss.Bus.Y())

    def _index_reads(self, gfm_lines: set[str]) -> None:
        """Vectorised reads: node -> section, PD element kinds and emergency/normal rating ratios."""
        dss, spec, section_of = self.dss, self.spec, self.section_of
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
        self._load_bus = load_bus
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
        # The base case; a scenario (RestorationGrid.set_scenario) scales these into the current ones.
        self.base_load_kw, self.base_load_kvar = np.array(rated), np.array(kvar)
        self.base_load_weight = np.array([weights.get(n, 1.0) for n in self.load_names])
        self.load_rated_kw, self.load_rated_kvar = self.base_load_kw.copy(), self.base_load_kvar.copy()
        self.load_weight = self.base_load_weight.copy()
        owner = {n: b for b, names in enumerate(self.breaker_loads) for n in names}
        self.load_breaker = np.array([owner.get(n, -1) for n in self.load_names])  # -1: always on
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

    def element_buses(self, element: str) -> list[str]:
        """The buses of an element's terminals (lower case, no node suffixes)."""
        self.dss.Circuit.SetActiveElement(element)
        return [b.split(".")[0].lower() for b in self.dss.CktElement.BusNames()]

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
