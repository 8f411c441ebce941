"""Breaker placement (method step 5): the head of every loaded lateral leaving a microgrid core, heaviest
first, then the heaviest section split where it best halves, until the plan's breaker budget is used;
each cut moved onto an existing switch or fuse on the same branch-free stretch."""

from __future__ import annotations

import math

import networkx as nx

from .case import Breaker, Microgrid
from .plans import CasePlan
from .topology import Topology, primary_line, subtree_kw


def _canonical(topo: Topology, buses: set[str], n: str, c: str) -> tuple[str, str]:
    """The same cut moved down a branch-free, load-free chain onto an existing switch or fuse."""
    tree, u, v = topo.tree, n, c
    while True:
        if tree.edges[u, v]["element"] in topo.switches:
            return u, v
        kids = [x for x in tree.successors(v) if x in buses]
        if len(kids) != 1 or topo.bus_kw.get(v, 0.0) or not primary_line(topo, v, kids[0]):
            return n, c
        u, v = v, kids[0]


def section_kw(topo: Topology, mg: Microgrid, child: str, stops: set[str]) -> tuple[float, int, set[str]]:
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
        kw, count, buses = section_kw(topo, mg, b.child, stops)
        b.kw, b.n_loads = kw, count
        out.append((kw, b, buses))
    return out


def _best_split(topo: Topology, mg: Microgrid, kw: float, buses: set):
    """The primary line inside a section that best halves its kW (ties: existing switches, same phasing)."""
    best = None
    for n in buses:
        for c in topo.tree.successors(n):
            if c not in buses or not primary_line(topo, n, c):
                continue
            below = section_kw(topo, mg, c, {b.child for b in mg.breakers})[0]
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
                if c in mg.buses and c not in mg.core and full[c] > 0 and primary_line(topo, n, c):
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


def place_breakers(topo: Topology, plan: CasePlan, microgrids: list[Microgrid]) -> None:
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
