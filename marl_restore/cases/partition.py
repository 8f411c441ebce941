"""Networked-microgrid cases cut out of stock feeders along their topology (networkx).

A :class:`CasePlan` says what a utility engineer decides (which part of the feeder is restored,
how many microgrids and breakers, how much DER); this module does the graph work and writes the
spec. Rerun it to regenerate or check the committed YAML::

    python -m marl_restore.cases ieee123 --write    # regenerate feeders/ieee123.yaml
    python -m marl_restore.cases ieee8500 --check   # exit 1 if the file is stale

Method (same for every feeder):
1. The stock feeder's bus graph, rooted at the substation source, with the stock open points removed.
2. The restored region is everything behind ``plan.head`` (opened at the outage: upstream is lost).
3. Microgrids: given boundary elements (existing switches), or a min-max balanced connected
   partition of the three-phase backbone (Kundu-Misra greedy, bisection on the bound). Boundaries
   between two microgrids are the coupling ties.
4. Each microgrid's core is the backbone path joining its ties; its DER sits on the core bus
   closest (load-weighted line length) to its load. Ties land on cores, so which DERs share an
   island never depends on breakers.
5. Breakers are primary lines: first the head of every lateral hanging off a core (largest first,
   laterals under ``plan.min_lateral_kw`` stay fused, not switched), then the heaviest section is
   split where it best halves, until the breaker budget is used. Loads left on a core are behind
   no breaker: they come on with the microgrid's DER at the first step (always on).
6. DER kW: each microgrid's unit first covers its core alone (the isolated post-outage solve's
   output and worst-phase current, with ``core_headroom``), then the rest of ``der_kw`` is shared
   in proportion to controllable load (largest remainder).
7. Priorities: in each microgrid the breaker section holding its largest three-phase service weighs
   ``plan.critical_weight``, every other load 1 (see :func:`_mark_critical`).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import networkx as nx

from ..grid.circuit import compile_master, new_context, series_elements
from ..grid.feeders import ensure_feeder
from ..grid.spec import spec_path

# OpenDSS length units -> km (0 = none: taken as km)
_UNIT_KM = {0: 1.0, 1: 1.609344, 2: 0.3048, 3: 1.0, 4: 1e-3, 5: 0.3048e-3, 6: 0.0254e-3, 7: 1e-5, 8: 1e-6}


@dataclass(frozen=True)
class MicrogridPlan:
    name: str
    boundary: str  # element whose downstream side is this microgrid (the head element, or a tie)
    breakers: int


@dataclass(frozen=True)
class CasePlan:
    name: str
    description: str
    master: str
    head: str  # opened at the outage; the restored region is behind it
    der_kw: float
    microgrids: tuple[MicrogridPlan, ...] = ()  # explicit boundaries, or:
    n_microgrids: int = 0  # balanced partition into this many microgrids
    breakers: int = 0  # with that breaker budget in total
    min_lateral_kw: float = 0.0
    kva_per_kw: float = 1.2
    der_step_kw: float = 10.0
    core_headroom: float = 1.25  # a unit carries its core alone with this margin on kW and worst-phase current
    critical_weight: float = 1.0  # weight of each microgrid's critical section (1: no priorities)
    bus_coords: str | None = None
    load_model: str = "constant_power"
    controls: dict = field(default_factory=dict)
    limits: dict = field(default_factory=dict)
    rationale: str = ""


@dataclass
class Topology:
    """The stock feeder as a tree rooted at the substation (closed, enabled PD elements)."""

    tree: nx.DiGraph  # parent -> child; edge attrs: element, kind, phases, km, switch
    root: str
    bus_kw: dict[str, float]
    bus_loads: dict[str, list[str]]
    bus_phases: dict[str, int]
    bus_kv: dict[str, float]
    switches: set[str]  # existing switches and fused lines (preferred breaker and tie positions)
    bus_load_phases: dict[str, set[int]]  # phases (nodes 1-3) the loads at each bus connect to

    def edge_of(self, element: str) -> tuple[str, str]:
        element = element.lower()
        for u, v, el in self.tree.edges(data="element"):
            if el == element:
                return u, v
        raise KeyError(f"element '{element}' is not a closed branch of the feeder")


def read_topology(master: Path, fuses: Path | None = None) -> Topology:
    dss = new_context()
    compile_master(dss, master)
    graph = nx.Graph()
    switches = set()
    for name, buses, is_open in series_elements(dss):
        if is_open:
            continue
        kind, km, is_switch = name.split(".")[0], 0.0, False
        if kind == "line":
            dss.Lines.Name(name.split(".", 1)[1])
            km = dss.Lines.Length() * _UNIT_KM.get(dss.Lines.Units(), 1.0)
            is_switch = dss.Lines.IsSwitch() or name.startswith("line.sw")
        for other in buses[1:]:
            if other != buses[0]:
                graph.add_edge(buses[0], other, element=name, kind=kind, km=km,
                               phases=dss.CktElement.NumPhases(), bus1=buses[0])
        if is_switch:
            switches.add(name)
    if fuses is not None and fuses.is_file():  # fuse positions (not compiled by the master)
        for line in fuses.read_text().splitlines():
            parts = line.split()
            if len(parts) > 2 and parts[0].lower() == "new" and parts[2].lower().startswith("line."):
                switches.add(parts[2].lower())
    dss.Circuit.SetActiveElement("vsource.source")
    root = dss.CktElement.BusNames()[0].split(".")[0].lower()
    tree = nx.bfs_tree(graph, root)
    for u, v in tree.edges:
        tree.edges[u, v].update(graph.edges[u, v])
    bus_kw, bus_loads, load_phases = {}, {}, {}
    for name in dss.Loads.AllNames():
        dss.Loads.Name(name)
        dss.Circuit.SetActiveElement(f"load.{name}")
        bus = dss.CktElement.BusNames()[0].split(".")[0].lower()
        bus_kw[bus] = bus_kw.get(bus, 0.0) + dss.Loads.kW()
        bus_loads.setdefault(bus, []).append(name)
        load_phases.setdefault(bus, set()).update(n for n in dss.CktElement.NodeOrder() if 0 < n < 4)
    phases, kv = {}, {}
    for bus in tree.nodes:
        dss.Circuit.SetActiveBus(bus)
        phases[bus] = len([n for n in dss.Bus.Nodes() if n > 0])
        kv[bus] = dss.Bus.kVBase()
    return Topology(tree, root, bus_kw, bus_loads, phases, kv, switches, load_phases)


def subtree_kw(tree: nx.DiGraph, bus_kw: dict[str, float], root: str) -> dict[str, float]:
    total = {}
    for n in nx.dfs_postorder_nodes(tree, root):
        total[n] = bus_kw.get(n, 0.0) + sum(total[c] for c in tree.successors(n))
    return total


def balanced_cuts(tree: nx.DiGraph, weight: dict[str, float], root: str, k: int, cuttable,
                  forced: frozenset[str] = frozenset()) -> list[str]:
    """Part roots (besides ``root``) splitting the tree into k connected parts of near-equal weight.

    Starts from the ``forced`` boundaries (existing switches), then repeatedly splits the heaviest
    part at the cuttable edge that best halves it.
    """
    roots = {root, *forced}

    def part_weights(r: str) -> dict[str, float]:  # weight below each bus of r's part, within it
        part = tree.subgraph(nx.dfs_preorder_nodes(tree.subgraph(set(tree) - (roots - {r})), r))
        return subtree_kw(part, weight, r)

    while len(roots) < k:
        best = None
        for r in sorted(roots):
            below = part_weights(r)
            for n, c in tree.edges(list(below)):
                if c not in below or not cuttable(n, c) or below[c] <= 0:
                    continue
                key = (-below[r], max(below[c], below[r] - below[c]), c)
                if best is None or key < best[0]:
                    best = (key, c)
        if best is None:
            raise ValueError(f"cannot cut the backbone into {k} parts")
        roots.add(best[1])
    return sorted(roots - {root})


@dataclass
class Breaker:
    element: str
    child: str  # first bus behind it
    kw: float = 0.0
    n_loads: int = 0
    note: str = ""
    service: tuple[float, str] = (0.0, "")  # largest three-phase service in the section: (kW, bus)
    weight: float = 1.0


@dataclass
class Microgrid:
    name: str
    root: str
    buses: set[str]
    core: set[str] = field(default_factory=set)
    der_bus: str = ""
    der_kw: float = 0.0
    budget: int = 0
    breakers: list[Breaker] = field(default_factory=list)
    ties: list[str] = field(default_factory=list)
    core_kw: float = 0.0  # load on the core (behind no breaker: always on)

    @property
    def controllable_kw(self) -> float:
        return sum(b.kw for b in self.breakers)


@dataclass
class Case:
    plan: CasePlan
    topo: Topology
    microgrids: list[Microgrid]
    ties: list[str]
    region_kw: float
    services: bool = False  # the region has three-phase services (else: critical = largest section)

    @property
    def critical_kw(self) -> float:
        return math.fsum(b.kw for mg in self.microgrids for b in mg.breakers if b.weight > 1)


def _region(topo: Topology, plan: CasePlan) -> tuple[str, set[str]]:
    _, top = topo.edge_of(plan.head)
    return top, nx.descendants(topo.tree, top) | {top}


def _primary_line(topo: Topology, u: str, v: str) -> bool:
    e = topo.tree.edges[u, v]
    return e["kind"] == "line" and topo.bus_kv[u] >= 1.0 and topo.bus_kv[v] >= 1.0


def _backbone_cuttable(topo: Topology):
    def ok(u, v):
        return _primary_line(topo, u, v) and topo.tree.edges[u, v]["phases"] == 3
    return ok


def _switch_boundaries(topo: Topology, backbone: nx.DiGraph, full: dict[str, float], top: str,
                       target: float) -> frozenset[str]:
    """Existing three-phase switches kept as microgrid boundaries: every one whose zone (its subtree
    less deeper kept zones) and the zone above it carry at least half a balanced part's load."""
    cuttable = _backbone_cuttable(topo)
    switches = [(u, v) for u, v in backbone.edges if topo.tree.edges[u, v]["element"] in topo.switches
                and cuttable(u, v)]
    depth = nx.shortest_path_length(backbone, top)
    kept: list[str] = []
    for _, v in sorted(switches, key=lambda e: -depth[e[1]]):  # deepest first
        below = [c for c in kept if c in nx.descendants(backbone, v)]
        if full[v] - sum(full[c] for c in below if not any(c in nx.descendants(backbone, o) for o in below)) >= target / 2:
            kept.append(v)
    while kept:  # the head zone must be worth a microgrid too
        outer = [c for c in kept if not any(c in nx.descendants(backbone, o) for o in kept if o != c)]
        if full[top] - sum(full[c] for c in outer) >= target / 2:
            break
        kept.remove(min(outer, key=lambda c: depth[c]))
    return frozenset(kept)


def _canonical(topo: Topology, buses: set[str], n: str, c: str) -> tuple[str, str]:
    """The same cut moved down a branch-free, load-free chain onto an existing switch or fuse."""
    tree, u, v = topo.tree, n, c
    while True:
        if tree.edges[u, v]["element"] in topo.switches:
            return u, v
        kids = [x for x in tree.successors(v) if x in buses]
        if len(kids) != 1 or topo.bus_kw.get(v, 0.0) or not _primary_line(topo, v, kids[0]):
            return n, c
        u, v = v, kids[0]


def partition(topo: Topology, plan: CasePlan) -> Case:
    tree = topo.tree
    top, region = _region(topo, plan)
    sub = tree.subgraph(region)
    if plan.microgrids:
        roots = [top if mg.boundary.lower() == plan.head.lower() else topo.edge_of(mg.boundary)[1]
                 for mg in plan.microgrids]
        names = [mg.name for mg in plan.microgrids]
        budgets = [mg.breakers for mg in plan.microgrids]
    else:
        three = {n for n in region if topo.bus_phases[n] == 3 and topo.bus_kv[n] >= 1.0}
        backbone = sub.subgraph(nx.node_connected_component(sub.subgraph(three).to_undirected(), top))
        # each backbone bus carries the load of everything hanging off it
        full = subtree_kw(sub, topo.bus_kw, top)
        weight = {n: full[n] - sum(full[c] for c in backbone.successors(n)) for n in backbone}
        forced = _switch_boundaries(topo, backbone, full, top, sum(weight.values()) / plan.n_microgrids)
        cuts = balanced_cuts(backbone, weight, top, plan.n_microgrids, _backbone_cuttable(topo), forced)
        depth = nx.shortest_path_length(sub, top)
        roots = [top] + sorted(cuts, key=lambda n: (depth[n], n))
        names = [f"mg{i + 1}" for i in range(len(roots))]
        budgets = [0] * len(roots)
    root_set = set(roots)
    microgrids = []
    for name, root, budget in zip(names, roots, budgets):
        buses, stack = set(), [root]
        while stack:  # the part: below root, stopping at other parts' roots
            n = stack.pop()
            buses.add(n)
            stack.extend(c for c in sub.successors(n) if c not in root_set)
        microgrids.append(Microgrid(name, root, buses, budget=budget))
    owner = {n: mg for mg in microgrids for n in mg.buses}
    ties = []
    for mg in microgrids:
        if mg.root != top:
            parent = next(iter(tree.predecessors(mg.root)))
            element = tree.edges[parent, mg.root]["element"]
            ties.append(element)
            mg.ties.append(element)
            owner[parent].ties.append(element)
    _place_ders(topo, microgrids, owner)
    _place_breakers(topo, plan, microgrids)
    _size_ders(plan, microgrids)
    services = _mark_critical(topo, plan, microgrids)
    return Case(plan, topo, microgrids, ties, math.fsum(topo.bus_kw.get(n, 0.0) for n in region), services)


def _place_ders(topo: Topology, microgrids: list[Microgrid], owner: dict[str, Microgrid]) -> None:
    undirected = topo.tree.to_undirected(as_view=True)
    for mg in microgrids:
        part = undirected.subgraph(mg.buses)
        terminals = {mg.root}
        for el in mg.ties:
            u, v = topo.edge_of(el)
            terminals |= {u, v} & mg.buses
        core = set()
        for t in terminals:
            core |= set(nx.shortest_path(part, mg.root, t))
        candidates = [n for n in core if topo.bus_phases[n] == 3]
        dist = {}
        for n in candidates:
            lengths = nx.single_source_dijkstra_path_length(part, n, weight="km")
            dist[n] = sum(kw * lengths[b] for b, kw in topo.bus_kw.items() if b in mg.buses)
        mg.der_bus = min(candidates, key=lambda n: (dist[n], n))
        mg.core = core


def _section_kw(topo: Topology, mg: Microgrid, child: str, stops: set[str]) -> tuple[float, int, set[str]]:
    buses, stack = set(), [child]
    while stack:
        n = stack.pop()
        buses.add(n)
        stack.extend(c for c in topo.tree.successors(n) if c in mg.buses and c not in stops)
    kw = math.fsum(topo.bus_kw.get(n, 0.0) for n in buses)  # fsum: the same for any set order
    return kw, sum(len(topo.bus_loads.get(n, [])) for n in buses), buses


def _breaker_sections(topo: Topology, mg: Microgrid) -> list:
    """(kW, breaker, buses) of each breaker's section; refreshes each breaker's kW and load count."""
    stops = {b.child for b in mg.breakers}
    out = []
    for b in mg.breakers:
        kw, count, buses = _section_kw(topo, mg, b.child, stops)
        b.kw, b.n_loads = kw, count
        out.append((kw, b, buses))
    return out


def _best_split(topo: Topology, mg: Microgrid, kw: float, buses: set):
    """The primary line inside a section that best halves its kW (ties: existing switches, same phasing)."""
    best = None
    for n in buses:
        for c in topo.tree.successors(n):
            if c not in buses or not _primary_line(topo, n, c):
                continue
            below = _section_kw(topo, mg, c, {b.child for b in mg.breakers})[0]
            if 0 < below < kw:
                el = topo.tree.edges[n, c]["element"]
                key = (max(below, kw - below), el not in topo.switches, topo.bus_phases[c] == topo.bus_phases[n], el)
                if best is None or key < best[0]:
                    best = (key, n, c)
    return best


def _place_lateral_breakers(topo: Topology, plan: CasePlan, microgrids: list[Microgrid], total_budget: int) -> int:
    """1. A breaker at the head of each loaded lateral off a core, heaviest first; returns how many."""
    tree = topo.tree
    full = {}
    for mg in microgrids:
        full.update(subtree_kw(tree.subgraph(mg.buses), topo.bus_kw, mg.root))
    laterals = []  # (kw, microgrid, parent, child)
    for mg in microgrids:
        for n in mg.core:
            for c in tree.successors(n):
                if c in mg.buses and c not in mg.core and full[c] > 0 and _primary_line(topo, n, c):
                    laterals.append((full[c], mg.name, n, c))
    laterals.sort(key=lambda x: (-x[0], x[1], x[3]))
    by_name = {mg.name: mg for mg in microgrids}
    used = 0
    for kw, name, n, c in laterals:
        mg = by_name[name]
        if kw < plan.min_lateral_kw or used >= total_budget:
            continue
        if plan.microgrids and len(mg.breakers) >= mg.budget:
            continue
        n, c = _canonical(topo, mg.buses, n, c)
        mg.breakers.append(Breaker(tree.edges[n, c]["element"], c))
        used += 1
    return used


def _place_breakers(topo: Topology, plan: CasePlan, microgrids: list[Microgrid]) -> None:
    """Lateral heads first, then split the heaviest section where it best halves, until the budget is used."""
    total_budget = plan.breakers or sum(mg.budget for mg in microgrids)
    used = _place_lateral_breakers(topo, plan, microgrids, total_budget)
    by_name = {mg.name: mg for mg in microgrids}
    while True:
        pool = [mg for mg in microgrids if (not plan.microgrids and used < total_budget)
                or (plan.microgrids and len(mg.breakers) < mg.budget)]
        if not pool:
            break
        candidates = []
        for mg in pool:
            for kw, b, buses in _breaker_sections(topo, mg):
                split = _best_split(topo, mg, kw, buses)
                if split:
                    candidates.append((kw, mg.name, split))
        if not candidates:
            raise ValueError(f"{plan.name}: breaker budget cannot be used (no section left to split)")
        kw, name, (_, n, c) = max(candidates, key=lambda x: (x[0], x[1]))
        n, c = _canonical(topo, by_name[name].buses, n, c)
        by_name[name].breakers.append(Breaker(topo.tree.edges[n, c]["element"], c))
        used += 1
    for mg in microgrids:
        _breaker_sections(topo, mg)
        mg.core_kw = max(0.0, math.fsum(topo.bus_kw.get(n, 0.0) for n in mg.buses) - mg.controllable_kw)
        depth = nx.shortest_path_length(topo.tree.subgraph(mg.buses), mg.root)
        mg.breakers.sort(key=lambda b: (depth[b.child], b.element))


def _mark_critical(topo: Topology, plan: CasePlan, microgrids: list[Microgrid]) -> bool:
    """Each microgrid's critical section weighs ``plan.critical_weight``: the one holding its largest
    three-phase service (a bus whose loads take all three phases), none in a microgrid without one.
    On a feeder with no three-phase service at all (IEEE8500: every customer behind a split-phase
    service transformer) each microgrid's largest section. Returns whether there were services."""
    for mg in microgrids:
        stops = {b.child for b in mg.breakers}
        for b in mg.breakers:
            buses = _section_kw(topo, mg, b.child, stops)[2]
            b.service = max(((topo.bus_kw[n], n) for n in buses if topo.bus_load_phases.get(n, set()) == {1, 2, 3}),
                            default=(0.0, ""))
    services = any(b.service[0] > 0 for mg in microgrids for b in mg.breakers)
    for mg in microgrids:
        pick = max(mg.breakers, key=lambda b: (b.service if services else (b.kw, ""), b.element))
        if plan.critical_weight != 1 and (pick.service[0] > 0 or not services):
            pick.weight = plan.critical_weight
    return services


def _size_ders(plan: CasePlan, microgrids: list[Microgrid], floors: list[float] | None = None) -> None:
    """Each unit its floor (kW, in der_step_kw steps), then largest-remainder shares of what is left of
    plan.der_kw in proportion to controllable load."""
    step = plan.der_step_kw
    base = [math.ceil(f / step - 1e-9) for f in floors] if floors else [0] * len(microgrids)
    spare = round(plan.der_kw / step) - sum(base)
    if spare < 0:
        raise ValueError(f"{plan.name}: der_kw {plan.der_kw} cannot cover the microgrid cores ({sum(base) * step} kW)")
    total = sum(mg.controllable_kw for mg in microgrids)
    exact = [spare * mg.controllable_kw / total for mg in microgrids]
    units = [math.floor(x) for x in exact]
    for i in sorted(range(len(exact)), key=lambda i: units[i] - exact[i])[:spare - sum(units)]:
        units[i] += 1
    for mg, b, u in zip(microgrids, base, units):
        mg.der_kw = (b + u) * step


def core_floors(case: Case, feeders_root: str | None = None) -> list[float]:
    """kW each unit needs to carry its microgrid's core alone: the isolated post-outage solve's output
    and worst-phase loading (current scales as 1 / rating), times the plan's headroom."""
    from ..grid import RestorationGrid, parse_spec

    import yaml

    spec = parse_spec(yaml.safe_load(render(case)), source=f"partition {case.plan.name}")
    result = RestorationGrid(spec, feeders_root=feeders_root, coupling="isolated").reset()
    return [case.plan.core_headroom * max(kw, loading * mg.der_kw)
            for kw, loading, mg in zip(result.der_kw, result.der_phase_loading, case.microgrids)]


# ---------------------------------------------------------------------------------------------- YAML
def _q(name: str) -> str:
    return f'"{name}"' if name[:1].isdigit() or not name.replace("_", "").replace("-", "").isalnum() else name


def _element(name: str) -> str:
    kind, rest = name.split(".", 1)
    return f"{kind.capitalize()}.{rest}"


def render(case: Case) -> str:
    plan = case.plan
    out = []
    out += ["# " + line if line else "#" for line in plan.rationale.strip().splitlines()]
    out += ["#", f"# Generated by `python -m marl_restore.cases {plan.name} --write` from the plan in",
            "# marl_restore/cases/partition.py (`--check` tells whether this file is up to date); edit the plan,",
            "# not this file. Per breaker: the first bus behind it, the kW and number of loads in its section.",
            "#", f"# Restored region: {case.region_kw:.0f} kW behind {_element(plan.head)}; "
            f"{sum(mg.controllable_kw for mg in case.microgrids):.0f} kW behind breakers, "
            f"{sum(mg.core_kw for mg in case.microgrids):.0f} kW on microgrid cores (behind no breaker, always on).", "#"]
    out += ["# " + line for line in _priorities_note(case)]
    out += [f"name: {plan.name}", f"description: {plan.description}", f"master: {plan.master}",
            f"load_model: {plan.load_model}"]
    if plan.bus_coords:
        out.append(f"bus_coords: {plan.bus_coords}")
    out.append(f"outage: [{_element(plan.head)}]")
    out += ["coupling:", "  mode: networked", f"  ties: [{', '.join(_element(t) for t in case.ties)}]"]
    if plan.controls:
        out.append("controls:")
        out += [f"  {k}: {v}" for k, v in plan.controls.items()]
    if plan.limits:
        out.append("limits:")
        out += [f"  {k}: {v}" for k, v in plan.limits.items()]
    out.append("ders:")
    for i, mg in enumerate(case.microgrids):
        kva = mg.der_kw * plan.kva_per_kw
        out.append(f"  - {{name: pv{i + 1}, bus: {_q(mg.der_bus)}, phases: 3, kw: {mg.der_kw:g}, kva: {kva:g}, "
                   f"mode: grid_forming}}")
    out.append("microgrids:")
    for i, mg in enumerate(case.microgrids):
        ties = ", ".join(_element(t) for t in mg.ties)
        buses = f"{len(mg.core)} bus{'es' if len(mg.core) > 1 else ''}"
        out.append(f"  # {mg.name}: {mg.controllable_kw:.0f} kW behind {len(mg.breakers)} breakers; core of "
                   f"{buses} from {mg.root} ({mg.core_kw:.0f} kW on it), ties {ties or 'none'}")
        out += [f"  - name: {mg.name}", f"    ders: [pv{i + 1}]", "    breakers:"]
        for b in mg.breakers:
            line = b.element.split(".", 1)[1]
            weight, why = "", ""
            if b.weight != 1:
                weight = f", weight: {b.weight:g}"
                why = (f"; critical: three-phase service at {b.service[1]} ({b.service[0]:.0f} kW)" if case.services
                       else "; critical: the microgrid's largest section")
            out.append(f"      - {{name: cb_{line}, line: {_q(line)}{weight}}}  # {b.child}: {b.kw:.1f} kW, "
                       f"{b.n_loads} loads{why}")
    return "\n".join(out) + "\n"


def _priorities_note(case: Case) -> list[str]:
    weight = case.plan.critical_weight
    if weight == 1:
        return ["Priorities: every load weighs 1."]
    if case.services:
        rule = ["Priorities: in each microgrid the breaker section holding its largest three-phase service (a bus",
                "whose loads take all three phases: hospitals, water and wastewater pumping and emergency",
                f"services are supplied that way) is critical and weighs {weight:g} in the objective, every other",
                "load 1. A microgrid with no three-phase service (single-phase laterals: homes and small shops)",
                "has no critical section."]
    else:
        rule = ["Priorities: every customer of this feeder is behind a split-phase service transformer, so the",
                "service type singles out no critical facility; each microgrid's largest breaker section stands",
                f"in for one: it is critical and weighs {weight:g} in the objective, every other load 1."]
    controllable = sum(mg.controllable_kw for mg in case.microgrids)
    return rule + [f"Critical: {case.critical_kw:.0f} kW of the {controllable:.0f} kW behind breakers "
                   f"({100 * case.critical_kw / controllable:.1f} %); `feeder.weights=uniform` weighs every load 1."]


# ---------------------------------------------------------------------------------------------- plans
RATIONALE_123 = """
IEEE 123-node feeder as five networked microgrids (Vu et al., Sec. III-B: 26 breakers split
10/5/3/3/5, 5 DERs, 2400 kW).

Outage: the substation and the feeder head are lost (a fault upstream of bus 13); Line.L10
(8-13) is opened, so buses 149-12 (300 kW: loads S1a-S12b) are outside every microgrid.
Microgrids follow the feeder's own sectionalizing switches: mg1 is the regulator-4 zone behind
Sw4 (67-100), mg2 the zone behind Sw3 (35-51), mg3 the zone at buses 13-18 (19-33 and the 34
lateral), mg4 the zone behind Sw5 (101-114), mg5 the zone behind Sw2 (52-66). The switches
Sw2-Sw5 are the ties: closed when networked (one island, a shared power budget), open when
isolated (each microgrid on its own DER).

Breakers are the feeder's lines where a utility puts reclosers and sectionalizers: the head of
every lateral leaving a microgrid core, then backbone sectionalizers that split the heaviest
section. Each breaker switches every load in the section behind it. The mg5 core (152-60) joins
its two ties, so its three directly connected loads (S52a, S53a, S60a: 100 kW, all on phase a)
are behind no breaker: they come on with pv5 at the first step (always on).

DERs: one three-phase grid-forming inverter per microgrid on its core, at the bus closest to the
microgrid's load (load-weighted line length), rated 1.2 kVA per kW for the feeder's reactive
demand (load power factor about 0.89); 2400 kW in total. Each unit first covers its core alone
(isolated post-outage output and worst-phase current, 25 % headroom: pv5 carries 100 kW on one
phase), the rest is shared in proportion to controllable load. In a networked island the largest
unit is the voltage reference and the others share demand in proportion to kW.

Controls: the line regulators inside the microgrids (reg3 at bus 25, reg4 at bus 160) are locked
at neutral tap. Their controls are set for flow from the substation; fed from inverters
downstream they would see reverse power and run to a tap limit, so restoration practice blocks
them. The four fixed capacitors (C83 600 kvar,
C88a/C90b/C92c 50 kvar) stay in service. Loads draw their rated kW/kvar (constant power, the
paper's power balance, as in ieee13). Limits: 0.95-1.05 pu (ANSI C84.1 range A) on every
energized node, line ampacity at normal rating.
"""

RATIONALE_8500 = """
IEEE 8500-node feeder as ten networked microgrids (Vu et al., Sec. III-C: 77 breakers, PV
totalling 2400 kW).

Outage: the substation is lost and the restoration covers the regulator-2 zone, everything behind
the existing three-phase switch 2002200004991174_sw (opened at the outage; upstream stays dark).
Microgrids: the zone's existing three-phase switches are kept as boundaries where both sides carry
at least half of a balanced microgrid's load (v9111, l9191, ln4625713, ln4625680; ln4641075 and
ln4625876 would leave zones too small), then the heaviest part is split at the three-phase
backbone line that best halves it until there are ten. Every boundary is a tie, closed when
networked and open when isolated. Each microgrid's core is the backbone path joining its ties.

Breakers are primary lines where a utility puts fuses, reclosers and sectionalizers (an existing
switch or fuse on the same branch-free stretch is used when there is one): the head of every
lateral of 15 kW or more leaving a core (smaller laterals stay fused, not switched), then
sectionalizers splitting the heaviest section until the 77 breakers are placed. Each breaker
switches every service transformer (and its customers) in the section behind it. Service
transformers hanging directly on a core, and unswitched laterals, are behind no breaker: they come
on with the microgrid's DER at the first step (always on) and draw on its budget.

DERs: one three-phase grid-forming PV inverter per microgrid on its core, at the bus closest to
its load (load-weighted line length), at 1.2 kVA per kW, 2400 kW in total. Each unit first covers
its core alone (the isolated post-outage output and worst-phase current with 25 % headroom: the
split-phase residential cores are far from balanced), the rest is shared in proportion to
controllable load. The largest unit in an island is the voltage reference; the others share
demand in proportion to kW.

Controls: the regulator-2 bank (the only regulator in the zone) is locked at neutral tap (its
controls are set for flow from the substation and would run away on reverse power fed from
downstream inverters). Capacitor banks are open: their controls trip on the loss of voltage,
and a 300-900 kvar bank alone in a 300 kW island would push its inverter into absorbing more
reactive power than it can. Loads draw their rated kW/kvar (constant power, as in ieee13).
Limits: 0.95-1.05 pu on every energized node, primary and secondary (ANSI C84.1 range A); lines at
normal ampacity; service transformers at their emergency rating (150 % of nameplate, as in the
stock data) for the duration of the restoration.
"""

PLANS = {
    "ieee123": CasePlan(
        name="ieee123",
        description="IEEE 123-node feeder, five networked microgrids, 26 breakers, 2400 kW DER",
        master="123Bus/IEEE123Master.dss",
        bus_coords="123Bus/BusCoords.dat",
        head="line.l10",
        der_kw=2400,
        microgrids=(MicrogridPlan("mg1", "line.sw4", 10), MicrogridPlan("mg2", "line.sw3", 5),
                    MicrogridPlan("mg3", "line.l10", 3), MicrogridPlan("mg4", "line.sw5", 3),
                    MicrogridPlan("mg5", "line.sw2", 5)),
        controls={"regulator_taps": "neutral", "capacitors": "base_case"},
        limits={"voltage_pu": "[0.95, 1.05]", "line_rating": "normal", "transformer_rating": "normal"},
        critical_weight=10,
        rationale=RATIONALE_123,
    ),
    "ieee8500": CasePlan(
        name="ieee8500",
        description="IEEE 8500-node feeder, ten networked microgrids, 77 breakers, 2400 kW PV",
        master="8500-Node/Master.dss",
        head="line.2002200004991174_sw",
        der_kw=2400,
        n_microgrids=10,
        breakers=77,
        min_lateral_kw=15.0,
        controls={"regulator_taps": "neutral", "capacitors": "open"},
        limits={"voltage_pu": "[0.95, 1.05]", "line_rating": "normal", "transformer_rating": "emergency"},
        critical_weight=10,
        rationale=RATIONALE_8500,
    ),
}


def build(name: str, feeders_root: str | None = None) -> Case:
    plan = PLANS[name]
    folder = ensure_feeder(plan.master.split("/")[0], feeders_root)
    topo = read_topology(folder.parent / plan.master, folder / "Fuses.DSS")
    case = partition(topo, plan)
    _size_ders(plan, case.microgrids, core_floors(case, feeders_root))
    return case


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case", choices=sorted(PLANS))
    parser.add_argument("--write", action="store_true", help="rewrite the bundled spec")
    parser.add_argument("--check", action="store_true", help="exit 1 if the bundled spec differs")
    parser.add_argument("--feeders-root", default=None)
    args = parser.parse_args(argv)
    text = render(build(args.case, args.feeders_root))
    path = spec_path(args.case)
    if args.write:
        path.write_text(text)
        print(f"wrote {path}")
    elif args.check:
        if not path.is_file() or path.read_text() != text:
            print(f"{path} is stale: rerun with --write", file=sys.stderr)
            return 1
        print(f"{path} is up to date")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
