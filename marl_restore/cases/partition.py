"""Networked-microgrid cases cut out of stock feeders along their topology (networkx).

A :class:`~.plans.CasePlan` says what a utility engineer decides (which part of the feeder is
restored, how many microgrids and breakers, how much DER); this module does the graph work
(breakers: :mod:`.breakers`) and :mod:`.render` writes the spec. Rerun it to regenerate or check
the committed YAML::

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

import math

import networkx as nx

from ..grid.feeders import ensure_feeder
from .breakers import place_breakers, section_kw
from .case import Case, Microgrid
from .plans import PLANS, CasePlan
from .render import render
from .topology import Topology, primary_line, read_topology, subtree_kw


def _region(topo: Topology, plan: CasePlan) -> tuple[str, set[str]]:
    _, top = topo.edge_of(plan.head)
    return top, nx.descendants(topo.tree, top) | {top}


def _backbone_cuttable(topo: Topology):
    def ok(u, v):
        return primary_line(topo, u, v) and topo.tree.edges[u, v]["phases"] == 3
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


def _microgrid_roots(topo: Topology, plan: CasePlan, top: str, sub: nx.DiGraph):
    """(root bus, name, breaker budget) of each microgrid: the plan's boundaries, or a balanced partition
    of the three-phase backbone (the budget is then the plan's total)."""
    if plan.microgrids:
        roots = [top if mg.boundary.lower() == plan.head.lower() else topo.edge_of(mg.boundary)[1]
                 for mg in plan.microgrids]
        return roots, [mg.name for mg in plan.microgrids], [mg.breakers for mg in plan.microgrids]
    three = {n for n in sub if topo.bus_phases[n] == 3 and topo.bus_kv[n] >= 1.0}
    backbone = sub.subgraph(nx.node_connected_component(sub.subgraph(three).to_undirected(), top))
    # each backbone bus carries the load of everything hanging off it
    full = subtree_kw(sub, topo.bus_kw, top)
    weight = {n: full[n] - sum(full[c] for c in backbone.successors(n)) for n in backbone}
    forced = _switch_boundaries(topo, backbone, full, top, sum(weight.values()) / plan.n_microgrids)
    cuts = balanced_cuts(backbone, weight, top, plan.n_microgrids, _backbone_cuttable(topo), forced)
    depth = nx.shortest_path_length(sub, top)
    roots = [top] + sorted(cuts, key=lambda n: (depth[n], n))
    return roots, [f"mg{i + 1}" for i in range(len(roots))], [0] * len(roots)


def partition(topo: Topology, plan: CasePlan) -> Case:
    tree = topo.tree
    top, region = _region(topo, plan)
    sub = tree.subgraph(region)
    roots, names, budgets = _microgrid_roots(topo, plan, top, sub)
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
    place_breakers(topo, plan, microgrids)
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


def _mark_critical(topo: Topology, plan: CasePlan, microgrids: list[Microgrid]) -> bool:
    """Each microgrid's critical section weighs ``plan.critical_weight``: the one holding its largest
    three-phase service (a bus whose loads take all three phases), none in a microgrid without one.
    On a feeder with no three-phase service at all (IEEE8500: every customer behind a split-phase
    service transformer) each microgrid's largest section. Returns whether there were services."""
    for mg in microgrids:
        stops = {b.child for b in mg.breakers}
        for b in mg.breakers:
            buses = section_kw(topo, mg, b.child, stops)[2]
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
    import yaml

    from ..grid import RestorationGrid, parse_spec

    spec = parse_spec(yaml.safe_load(render(case)), source=f"partition {case.plan.name}")
    result = RestorationGrid(spec, feeders_root=feeders_root, coupling="isolated").reset()
    return [case.plan.core_headroom * max(kw, loading * mg.der_kw)
            for kw, loading, mg in zip(result.der_kw, result.der_phase_loading, case.microgrids)]


def build(name: str, feeders_root: str | None = None) -> Case:
    plan = PLANS[name]
    folder = ensure_feeder(plan.master.split("/")[0], feeders_root)
    topo = read_topology(folder.parent / plan.master, folder / "Fuses.DSS")
    case = partition(topo, plan)
    _size_ders(plan, case.microgrids, core_floors(case, feeders_root))
    return case
