"""What the MILP needs from a restoration grid, read through its public methods only.

Static (per feeder, built once): the islands the ties fix, each a tree of breaker sections hanging off
its always-energized core; the reactive injection of each section's shunts. Per scenario: the
per-phase split of each section's demand (measured at its boundary in one reference solve with every
breaker closed, :meth:`Network.refresh`), and (:meth:`Network.scenario`) demand lower bounds per
section and phase, weights, DER limits and the sections behind breakers out of service.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np
from networkx.utils import UnionFind

from ...grid import RestorationGrid


class MILPModelError(ValueError):
    """The case breaks an assumption of the MILP (a loop of breakers, a breaker joining two islands)."""


@dataclass
class Island:
    """Sections fed by the DERs of one tie-connected group; the controllable ones form a tree."""

    core: list[int]  # energized with every breaker open (they hold the DERs)
    sections: list[int] = field(default_factory=list)  # behind breakers, parents before children
    parent: dict[int, int] = field(default_factory=dict)  # section -> the section its breaker joins
    breaker: dict[int, int] = field(default_factory=dict)  # section -> its breaker
    ders: list[int] = field(default_factory=list)
    reference: int = -1  # the largest grid-forming DER: the engine's voltage reference

    def children(self, s: int) -> list[int]:
        return [t for t in self.sections if self.parent[t] == s]

    def subtree(self, s: int) -> set[int]:
        out, frontier = {s}, [s]
        while frontier:
            frontier = [t for u in frontier for t in self.children(u)]
            out.update(frontier)
        return out


@dataclass
class ScenarioData:
    """Per-scenario numbers of the model (arrays indexed by section, phase column 0-2, or DER)."""

    demand_p: np.ndarray  # kW lower bound per section and phase
    demand_q: np.ndarray  # kvar lower bound (loads less the most the shunts can inject)
    weight: np.ndarray  # weighted rated kW of each section's controllable loads
    core_weighted: float  # weighted rated kW of the always-on loads
    der_kw: np.ndarray  # kW cap with the engine's tolerance
    der_phase_kva: np.ndarray  # per-phase apparent-power bound of a PQ unit (per_phase rating)
    der_source_phase_kva: np.ndarray  # the same for a grid-forming unit while it is the reference
    der_kva: np.ndarray  # three-phase apparent-power bound (total rating)
    forbidden: set[int]  # sections behind a breaker that may not close
    load_kw: np.ndarray  # per load: the least kW it draws in the voltage band (rated x factor)


@dataclass
class LossGroups:
    """Lines whose downstream side holds no source, grouped by the loads downstream of them.

    Group g: the loads ``order[start[g]:end[g]]`` (spec load indices, in a depth-first order of the
    island's bus tree, so a subtree's loads are contiguous) lie downstream; ``r[g]`` and ``x[g]`` are
    the group's lines' sum of lambda_min(R) / (conductors x (v_max kV_LN)^2 x 1000) and the same with X:
    the group's series losses are at least ``r[g] x flow^2`` kW and ``x[g] x flow^2`` kvar for the kW
    ``flow`` its downstream loads draw (docs/optimum.md, "Loss bound")."""

    order: np.ndarray
    start: np.ndarray
    end: np.ndarray
    r: np.ndarray
    x: np.ndarray


@dataclass
class Network:
    grid: RestorationGrid
    islands: list[Island]
    island_of: dict[int, int]  # section -> island
    split: np.ndarray  # (n_sections, 3) share of a section's demand on each phase (rows sum to 1 or 0)
    shunt_kvar: np.ndarray  # (n_sections, 3) shunt injection at nominal voltage
    core_loss: np.ndarray  # (n_sections, 2) transformer no-load kW and magnetizing kvar, at least
    losses: list[LossGroups] = field(default_factory=list)  # per island

    def refresh(self) -> None:
        """Re-measure the phase split under the grid's active scenario (its load scales move it), as
        ``read_network`` would: a reused network then gives a fresh build's model."""
        self.split = _phase_split(self.grid)
        self.grid.reset()

    def scenario(self) -> ScenarioData:
        """The grid's active scenario in the model's terms (every bound a relaxation, docs/optimum.md)."""
        grid, lim = self.grid, self.grid.spec.limits
        v_lo, v_hi = lim.voltage_pu
        # constant-power loads draw their rating in the band; voltage-dependent ones at least this share
        factor = 1.0 if grid.spec.load_model == "constant_power" else min(1.0, v_lo) ** 2
        n = grid.n_sections
        kw = np.bincount(grid.load_section, grid.load_rated_kw, minlength=n) * factor
        kvar = np.bincount(grid.load_section, grid.load_rated_kvar, minlength=n) * factor
        controllable = ~grid.load_always_on
        weighted = grid.load_rated_kw * grid.load_weight
        tol = 1.0 + lim.der_tolerance
        phases = np.array([len(p) for p in grid.der_nodes])
        forbidden = {grid.breaker_sections[b][1] for b in grid.forbidden}
        # the reference's phase current through its Vsource, whose terminal voltage is at most its EMF
        # plus the drop on its series impedance (not v_max: docs/optimum.md, row 6)
        amps = grid.der_rated_amps * tol
        source_kva = amps * (grid.der_source_kv + grid.source_impedance_ohms * amps / 1000.0)
        return ScenarioData(
            demand_p=kw[:, None] * self.split, demand_q=kvar[:, None] * self.split - self.shunt_kvar * v_hi ** 2,
            weight=np.bincount(grid.load_section[controllable], weighted[controllable], minlength=n),
            core_weighted=float(weighted[~controllable].sum()), der_kw=np.asarray(grid.der_kw_cap) * tol,
            der_phase_kva=grid.der_kva_cap / phases * v_hi * tol, der_source_phase_kva=source_kva,
            der_kva=grid.der_kva_cap * tol,
            forbidden=forbidden, load_kw=grid.load_rated_kw * factor)


def _islands(grid: RestorationGrid) -> list[Island]:
    """Tie-connected groups holding a grid-forming DER, and the breaker tree hanging off each."""
    uf = UnionFind(range(grid.n_sections))
    for a, b in grid.tie_sections:
        uf.union(a, b)
    roots: dict = {}
    for i, (s, gfm) in enumerate(zip(grid.der_section, grid.der_grid_forming)):
        if gfm:
            roots.setdefault(uf[s], len(roots))
    islands = [Island(core=sorted(s for s in range(grid.n_sections) if uf[s] == r)) for r in roots]
    owner = {s: k for k, isl in enumerate(islands) for s in isl.core}
    adjacency: dict[int, list[tuple[int, int]]] = {}
    for b, (u, v) in enumerate(grid.breaker_sections):
        adjacency.setdefault(u, []).append((b, v))
        adjacency.setdefault(v, []).append((b, u))
    frontier, seen = sorted(owner), set()
    while frontier:
        nxt = []
        for s in frontier:
            for b, t in adjacency.get(s, []):
                if b in seen:
                    continue
                seen.add(b)
                if t in owner:
                    raise MILPModelError(f"breaker '{grid.breaker_names[b]}' closes a loop or joins two islands; "
                                         "the MILP needs a radial breaker tree per island")
                island = islands[owner[s]]
                owner[t] = owner[s]
                island.sections.append(t)
                island.parent[t], island.breaker[t] = s, b
                nxt.append(t)
        frontier = nxt
    return _with_ders(grid, islands, owner)


def _with_ders(grid: RestorationGrid, islands: list[Island], owner: dict[int, int]) -> list[Island]:
    for i, s in enumerate(grid.der_section):
        if s not in owner:
            continue
        island = islands[owner[s]]
        if s not in island.core:
            raise MILPModelError(f"DER '{grid.der_names[i]}' sits behind a breaker; the MILP needs every DER "
                                 "on a microgrid core")
        island.ders.append(i)
    for island in islands:
        gfm = [i for i in island.ders if grid.der_grid_forming[i]]
        island.reference = max(gfm, key=lambda i: (grid.der_kva_cap[i], -i))  # as the engine picks it
    return islands


def _phase_split(grid: RestorationGrid) -> np.ndarray:
    """Each section's share of its active power on each phase, from one solve with every breaker closed."""
    flows = grid.section_phase_power((1,) * len(grid.breaker_names)).real.clip(min=0.0)
    total = flows.sum(axis=1, keepdims=True)
    return np.divide(flows, total, out=np.zeros_like(flows), where=total > 1e-9)


def read_network(grid: RestorationGrid) -> Network:
    """The static part of the model (one reference solve), then the grid is back at post-outage."""
    islands = _islands(grid)
    island_of = {s: k for k, isl in enumerate(islands) for s in [*isl.core, *isl.sections]}
    split = _phase_split(grid)
    shunt = grid.section_shunt_kvar()
    core = grid.section_core_losses()
    losses = _loss_groups(grid, islands)
    grid.reset()
    return Network(grid, islands, island_of, split, shunt, core, losses)


def _loss_groups(grid: RestorationGrid, islands: list[Island]) -> list[LossGroups]:
    """Per island: the bridges of its bus graph (every breaker closed) whose far side holds no source,
    grouped by their downstream loads. A bridge carries all the power its far side consumes, and
    nothing feeds that side but the bridge (docs/optimum.md, "Loss bound")."""
    graph, load_bus, sources = grid.series_network()
    v_hi = grid.spec.limits.voltage_pu[1]
    loads_at: dict[str, list[int]] = {}
    for i, name in enumerate(grid.load_names):
        loads_at.setdefault(load_bus[name], []).append(i)
    out = []
    for island in islands:
        members = set(island.core) | set(island.sections)
        buses = [b for b in graph.nodes if grid.section_of.get(b) in members]
        sub = graph.subgraph(buses)
        simple = nx.Graph(sub)
        parallel = {frozenset((u, v)) for u, v in simple.edges if sub.number_of_edges(u, v) > 1}
        bridges = {frozenset(e) for e in nx.bridges(simple)} - parallel
        roots = [grid.spec.ders[i].bus.split(".")[0].lower() for i in island.ders]
        pre, enter, leave, order, n_src = {}, {}, {}, [], 0
        for root in roots:  # depth-first from a source bus: a bus's subtree is one interval of order
            if root in pre or root not in simple:
                continue
            pre[root], enter[root] = len(pre), (len(order), n_src)
            order.extend(loads_at.get(root, []))
            n_src += root in sources
            stack = [(root, iter(simple[root]))]
            while stack:
                bus, it = stack[-1]
                nxt = next((b for b in it if b not in pre), None)
                if nxt is None:
                    leave[bus] = (len(order), n_src)
                    stack.pop()
                    continue
                pre[nxt], enter[nxt] = len(pre), (len(order), n_src)
                order.extend(loads_at.get(nxt, []))
                n_src += nxt in sources
                stack.append((nxt, iter(simple[nxt])))
        groups: dict[tuple[int, int], list[float]] = {}
        for u, v, data in sub.edges(data=True):
            if frozenset((u, v)) not in bridges or (data["r_min"] <= 0 and data["x_min"] <= 0):
                continue
            if u not in pre or v not in pre:
                continue
            child = v if pre[v] > pre[u] else u  # a bridge is an edge of every depth-first tree
            if data.get("near") == child:  # a transformer's bound needs winding 1 on the source side
                continue
            (start, s0), (end, s1) = enter[child], leave[child]
            if s1 > s0 or end <= start:  # a source downstream, or no load: no bound from this line
                continue
            kv = data["kv"] * v_hi
            scale = 1.0 / (max(data["conductors"], 1) * kv * kv * 1000.0) if kv > 0 else 0.0
            acc = groups.setdefault((start, end), [0.0, 0.0])
            acc[0] += data["r_min"] * scale
            acc[1] += data["x_min"] * scale
        keys = sorted(groups)
        out.append(LossGroups(order=np.asarray(order, dtype=np.int64),
                              start=np.array([k[0] for k in keys], dtype=np.int64),
                              end=np.array([k[1] for k in keys], dtype=np.int64),
                              r=np.array([groups[k][0] for k in keys]), x=np.array([groups[k][1] for k in keys])))
    return out
