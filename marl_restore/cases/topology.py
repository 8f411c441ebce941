"""The stock feeder as the partition tool reads it: a bus tree rooted at the substation source (closed,
enabled series elements), with each bus's load, phases and base voltage, and the existing switches."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import networkx as nx

from ..grid.dss import compile_master, new_context, series_elements

# OpenDSS length units -> km (0 = none: taken as km)
_UNIT_KM = {0: 1.0, 1: 1.609344, 2: 0.3048, 3: 1.0, 4: 1e-3, 5: 0.3048e-3, 6: 0.0254e-3, 7: 1e-5, 8: 1e-6}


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


def primary_line(topo: Topology, u: str, v: str) -> bool:
    """A line (not a transformer) on the primary (both ends at 1 kV or more)."""
    e = topo.tree.edges[u, v]
    return e["kind"] == "line" and topo.bus_kv[u] >= 1.0 and topo.bus_kv[v] >= 1.0
