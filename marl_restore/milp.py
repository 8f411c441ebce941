"""Verified MILP optimum of a restoration case: three-phase LinDistFlow + HiGHS, checked in OpenDSS.

Model (all data read from the grid's own OpenDSS engine; powers per phase):
- Sections energized (binary e) follow the radial section tree rooted at the DER (core) sections,
  which are always energized: e_child <= e_parent, and a breaker is closed exactly when the section
  behind it is energized. Objective: the paper's sum of weight x rated kW over energized sections.
- Squared voltages v per phase node, in the spec's band; the island's reference DER bus at 1 pu.
  Branch flows P, Q per phase: v_j = t^2 v_i - 2 Re(gamma conj(Z) S) (Gan & Low's linearized
  multiphase DistFlow; Z per unit from the element's YPrim, gamma the balanced phase-angle matrix).
  Breakers need no big-M: behind an open breaker everything is dead, so its flow is zero.
- Loads at their nodes, linear in v for constant-Z (P0 v) and constant-I (secant of sqrt(v) over
  the band) models, times e by McCormick (exact for binary e). Capacitors: P/Q = Re/Im(y) v e.
- Every leaf part of the feeder without a switch or DER (laterals, service transformers and their
  customers) is lumped at its head with its power and voltage drops from a reference OpenDSS solve
  with every breaker closed; thermal limits inside a lump depend only on its own load.
- DERs: kW cap, outer kVA polygon, and the engine's sharing (every unit carries its kW share of the
  island's output; the largest grid-forming unit is the reference).
- Losses: per-branch variables bounded below by tangent planes of the convex loss quadratic
  (outer approximation, refined on the LP relaxation before the first solve), summed per island.
- Line and transformer limits: outer octagons on the per-phase apparent power.

Islands fixed by the ties are independent, so each gets its own MILP. Every answer is re-checked
with ``grid.evaluate_fresh``. A failed island gets loss tangents at the failed point, a cover cut on
its energized sections (more load in the same island only worsens a capacity, voltage or thermal
violation) and, when a DER was over capacity, a loss allowance equal to the generation the model
missed (a smaller usable capacity); it is re-solved until the check passes. Rounds are reported.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import highspy
import networkx as nx
import numpy as np
from networkx.utils import UnionFind

from .grid import GridResult, RestorationGrid

ALPHA = np.exp(-2j * np.pi / 3)
PHASE_ANGLE = {1: 0.0, 2: -2 * np.pi / 3, 3: 2 * np.pi / 3}
PHASE_INDEX = {1: 0, 2: 1, 3: 2}
MODELLED = ("line.", "transformer.", "reactor.", "capacitor.", "load.")
KVA_SIDES = 32  # polygon sides for DER apparent-power limits
VOLTAGE_SCALE = 100.0  # model voltage unit: 1 % of squared pu away from 1
POWER_SCALE = 1000.0  # kW per model power unit (MW) keeps voltage-drop coefficients near 1e-3
REFERENCE_MARGIN = 1.25  # a limit is modelled only if 1.25 x the all-on reference flow reaches it
LOSS_FLOOR_KW = 1e-3  # branches losing less with every load on are taken as lossless
TANGENT_SCALES = (0.5, 1.0)  # initial loss tangents, fractions of the all-on flows
LOSS_TOLERANCE_KW = 0.1  # LP warm-up stops once island losses undershoot the quadratic by less
ALLOWANCE_MARGIN_KW = 0.05  # added to a measured generation shortfall
BRANCH_TANGENT_KW = 1e-3  # a branch gets a new tangent when its loss variable undershoots this much
# presolve with HiGHS's default 1e-6 MIP feasibility tolerance once cut off a better answer on IEEE8500
HIGHS_OPTIONS = {"mip_feasibility_tolerance": 1e-9, "mip_rel_gap": 1e-4}


class MILPModelError(ValueError):
    """The case breaks an assumption of the MILP (meshed section graph, islands joined by breakers)."""


# ---------------------------------------------------------------------------------------------- LP
class _Model:
    """Columns and rows accumulated in numpy-friendly lists, passed to HiGHS in one go."""

    def __init__(self):
        self.lb, self.ub, self.cost, self.integer = [], [], [], []
        self.rows_lo, self.rows_hi, self.row_idx, self.row_val = [], [], [], []

    def var(self, lb=-math.inf, ub=math.inf, cost=0.0, integer=False) -> int:
        self.lb.append(lb)
        self.ub.append(ub)
        self.cost.append(cost)
        self.integer.append(integer)
        return len(self.lb) - 1

    def row(self, terms: dict[int, float] | list[tuple[int, float]], lo=-math.inf, hi=math.inf) -> None:
        items = terms.items() if isinstance(terms, dict) else terms
        idx, val = [], []
        for i, v in items:
            if v != 0.0:
                idx.append(i)
                val.append(v)
        self.rows_lo.append(lo)
        self.rows_hi.append(hi)
        self.row_idx.append(idx)
        self.row_val.append(val)

    def highs(self, options: dict, relax: bool = False) -> highspy.Highs:
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        for k, v in options.items():
            h.setOptionValue(k, v)
        lp = highspy.HighsLp()
        n = len(self.lb)
        lp.num_col_, lp.num_row_ = n, len(self.rows_lo)
        lp.col_cost_ = np.array(self.cost)
        lp.col_lower_ = np.array(self.lb)
        lp.col_upper_ = np.array(self.ub)
        lp.row_lower_ = np.array(self.rows_lo)
        lp.row_upper_ = np.array(self.rows_hi)
        starts = np.cumsum([0] + [len(r) for r in self.row_idx])
        lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
        lp.a_matrix_.start_ = starts
        lp.a_matrix_.index_ = np.array([i for r in self.row_idx for i in r], dtype=np.int32)
        lp.a_matrix_.value_ = np.array([v for r in self.row_val for v in r])
        lp.integrality_ = [highspy.HighsVarType.kInteger if b and not relax else highspy.HighsVarType.kContinuous
                           for b in self.integer]
        lp.sense_ = highspy.ObjSense.kMaximize
        h.passModel(lp)
        return h


# ---------------------------------------------------------------------------------------------- data
@dataclass
class _Branch:
    element: str
    i: list[int]  # node indices, sending end
    j: list[int]  # receiving end (same phase order)
    phases: list[int]
    drop_p: np.ndarray  # (n, n): v_j = ratio2 * v_i - drop_p @ P - drop_q @ Q
    drop_q: np.ndarray
    ratio2: float
    loss_p: np.ndarray  # (2n, 2n) quadratic form of losses in [P; Q]
    loss_q: np.ndarray
    limit_kva: float | None  # per phase
    group: int


@dataclass
class Network:
    """The linear model's data, read once from a RestorationGrid."""

    grid: RestorationGrid
    nodes: list[tuple[str, int]]
    node_section: np.ndarray
    branches: list[_Branch]
    load_pq: dict  # node -> list of (section, p0, q0, dp, dq): consumption p0 e + dp v e
    lump_drop: dict  # node -> list of (section, drop_low, drop_high) in squared pu
    group_of_section: dict[int, int]
    groups: list[dict]  # per island: sections, ders, reference (DER index)
    parent: dict[int, tuple[int, int]]  # section -> (breaker, parent section); roots are DER sections
    section_weight: dict[int, float]
    forced_off: set[int]  # sections whose own lumped equipment is overloaded
    reference_flows: dict[str, np.ndarray]  # branch -> [P; Q] of the reference solve


def _yprim(dss) -> np.ndarray:
    y = np.asarray(dss.CktElement.YPrim())
    n = int(round(math.sqrt(len(y) // 2)))
    return (y[0::2] + 1j * y[1::2]).reshape(n, n)


def _loss_forms(z_pu: np.ndarray, phases: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Real symmetric M_p, M_q with losses = x^T M x, x = [P; Q] per phase in kVA (1 kVA base)."""
    n = len(phases)
    theta = np.array([PHASE_ANGLE[p] for p in phases])

    def loss(x):
        s = x[:n] + 1j * x[n:]
        conj_i = s * np.exp(-1j * theta)  # conj(current) with |v| = 1
        i = np.conj(conj_i)
        val = conj_i @ z_pu @ i
        return val.real, val.imag

    basis = np.eye(2 * n)
    mp, mq = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, 2 * n))
    diag = [loss(basis[a]) for a in range(2 * n)]
    for a in range(2 * n):
        for b in range(2 * n):
            both = loss(basis[a] + basis[b])
            mp[a, b] = (both[0] - diag[a][0] - diag[b][0]) / 2
            mq[a, b] = (both[1] - diag[a][1] - diag[b][1]) / 2
        mp[a, a], mq[a, a] = diag[a]
    return mp, mq


def _sections_tree(grid: RestorationGrid):
    """Groups (islands fixed by the ties) and the breaker tree hanging off them."""
    der_sections = {s for s, gfm in zip(grid.der_section, grid.der_grid_forming) if gfm}
    uf = UnionFind(range(grid.n_sections))
    for a, b in grid.tie_sections:
        uf.union(a, b)
    roots = {}
    for s in sorted(der_sections):
        roots.setdefault(uf[s], len(roots))
    group_of = {s: roots[uf[s]] for s in range(grid.n_sections) if uf[s] in roots}
    adjacency: dict[int, list[tuple[int, int]]] = {}
    for b, (u, v) in enumerate(grid.breaker_sections):
        adjacency.setdefault(u, []).append((b, v))
        adjacency.setdefault(v, []).append((b, u))
    parent = {}
    frontier = sorted(group_of)
    seen_breakers = set()
    while frontier:
        nxt = []
        for s in frontier:
            for b, t in adjacency.get(s, []):
                if b in seen_breakers:
                    continue
                seen_breakers.add(b)
                if t in group_of:
                    name = grid.breaker_names[b]
                    if group_of[t] != group_of[s]:
                        raise MILPModelError(f"breaker '{name}' joins two islands fed by different DERs; the "
                                             "MILP needs islands fixed by the ties")
                    raise MILPModelError(f"breaker '{name}' closes a loop in the section graph; the MILP "
                                         "needs a radial section tree")
                group_of[t] = group_of[s]
                parent[t] = (b, s)
                nxt.append(t)
        frontier = nxt
    groups = []
    for k in range(len(roots)):
        secs = {s for s, g in group_of.items() if g == k}
        ders = [i for i, s in enumerate(grid.der_section) if s in secs]
        gfm = [i for i in ders if grid.der_grid_forming[i]]
        ref = max(gfm, key=lambda i: (grid.der_kva_cap[i], -i))
        for i in ders:
            if grid.der_section[i] in parent:
                raise MILPModelError(f"DER '{grid.der_names[i]}' sits behind a breaker; the MILP needs every "
                                     "DER on an always-energized section")
        groups.append({"sections": secs, "ders": ders, "reference": ref})
    return group_of, groups, parent


def read_network(grid: RestorationGrid) -> Network:
    """Everything the MILP needs, from the grid's OpenDSS engine and one reference solve."""
    dss, spec = grid.dss, grid.spec
    group_of, groups, parent = _sections_tree(grid)
    live = set(group_of)
    breaker_of = {el: b for b, el in enumerate(grid.breaker_elements)}
    tie_elements = {t.lower() for t in spec.ties}
    outage = {o.lower() for o in spec.outage}
    gfm_lines = {f"line.{d.name}_gfm" for d in spec.ders}

    # Reference solve: every breaker closed (all live sections energized) for lumps and tangents.
    reference = grid.evaluate_fresh((1,) * len(grid.breaker_names))
    if not reference.converged:
        raise MILPModelError(f"{spec.name}: the reference solve (every breaker closed) does not converge")
    vmag = dict(zip((n.lower() for n in dss.Circuit.AllNodeNames()), dss.Circuit.AllBusMagPu()))
    kv_base = {}

    def base(bus):
        if bus not in kv_base:
            dss.Circuit.SetActiveBus(bus)
            kv_base[bus] = dss.Bus.kVBase()
        return kv_base[bus]

    # Element inventory over the live part.
    elements = {}
    graph = nx.Graph()
    for name in dss.Circuit.AllElementNames():
        lname = name.lower()
        dss.Circuit.SetActiveElement(name)
        if not lname.startswith(MODELLED) or lname in gfm_lines or not dss.CktElement.Enabled():
            continue
        buses = [b.split(".")[0].lower() for b in dss.CktElement.BusNames()]
        if not any(grid.section_of.get(b) in live for b in buses):
            continue
        nt, nc = dss.CktElement.NumTerminals(), dss.CktElement.NumConductors()
        elements[lname] = {"buses": buses, "nodes": np.array(dss.CktElement.NodeOrder()).reshape(nt, nc)}
        kind = lname.split(".")[0]
        if kind in ("line", "transformer", "reactor") and nt >= 2 and len(set(buses)) > 1:
            if lname in outage or (lname in tie_elements and spec.coupling == "isolated") or not all(
                    grid.section_of.get(b) in live for b in buses):
                del elements[lname]
                continue
            if lname not in breaker_of and any(dss.CktElement.IsOpen(t + 1, 0) for t in range(nt)):
                del elements[lname]
                continue
            for other in buses[1:]:
                if graph.has_edge(buses[0], other):
                    graph.edges[buses[0], other]["elements"].append(lname)
                else:
                    graph.add_edge(buses[0], other, elements=[lname])

    # Lumps: every leaf part of the feeder holding no switch and no DER (laterals, service
    # transformers and their customers) is replaced by its head power and voltage drops from the
    # reference solve; it lies in one section, so all of it is on or off together.
    switching = set(breaker_of) | tie_elements
    der_buses = {d.bus.split(".")[0] for d in spec.ders}
    lumped_bus: dict[str, str] = {}  # bus -> primary bus of its lump
    lump_of: dict[str, tuple[str, list[str]]] = {}  # lump root element -> (primary bus, lumped buses)
    for component in nx.connected_components(graph):
        root = next((b for b in sorted(component) if b in der_buses), None)
        if root is None:
            continue
        tree = nx.bfs_tree(graph.subgraph(component), root)
        below_ok = {}
        for n in nx.dfs_postorder_nodes(tree, root):
            below_ok[n] = n not in der_buses and all(
                below_ok[c] and not set(graph.edges[n, c]["elements"]) & switching for c in tree.successors(n))
        for u, v in nx.bfs_edges(tree, root):
            els = graph.edges[u, v]["elements"]
            if u in lumped_bus:
                lumped_bus[v] = lumped_bus[u]
            elif below_ok[v] and not set(els) & switching:  # a leaf part with no switch, no DER
                lumped_bus[v] = u
                members = [v, *nx.descendants(tree, v)]
                for el in els:
                    lump_of[el] = (u, members)

    # Nodes of the modelled (primary) network.
    nodes, index = [], {}
    for el, info in elements.items():
        for bus, term in zip(info["buses"], info["nodes"]):
            if bus in lumped_bus or grid.section_of.get(bus) not in live:
                continue
            for ph in term:
                if 1 <= ph <= 3 and (bus, int(ph)) not in index:
                    index[(bus, int(ph))] = len(nodes)
                    nodes.append((bus, int(ph)))
    for d in spec.ders:
        bus = d.bus.split(".")[0]
        dss.Circuit.SetActiveBus(bus)
        for ph in dss.Bus.Nodes():
            if 1 <= ph <= 3 and (bus, ph) not in index:
                index[(bus, ph)] = len(nodes)
                nodes.append((bus, ph))
    node_section = np.array([grid.section_of[b] for b, _ in nodes])

    lim = spec.limits
    load_pq: dict[int, list] = {}
    lump_drop: dict[int, list] = {}
    branches: list[_Branch] = []
    reference_flows = {}
    forced_off: set[int] = set()

    def add_pq(node, section, p0, q0, dp=0.0, dq=0.0):
        load_pq.setdefault(node, []).append((section, p0, q0, dp, dq))

    ideal = {grid.breaker_elements[i] for i, b in enumerate(spec.breakers) if not b.line}

    def rating(el: str) -> float | None:
        mode = lim.transformer_rating if el.startswith("transformer.") else lim.line_rating
        if mode == "ignore" or el in ideal:
            return None
        dss.Circuit.SetActiveElement(el)
        amps = dss.CktElement.NormalAmps() if mode == "normal" else dss.CktElement.EmergAmps()
        return amps if amps > 0 else None

    for el, info in elements.items():
        kind = el.split(".")[0]
        buses, term_nodes = info["buses"], info["nodes"]
        dss.Circuit.SetActiveElement(el)
        section = grid.section_of.get(buses[0])
        if el in lump_of or any(b in lumped_bus for b in buses):
            if kind in ("line", "transformer") and (amps := rating(el)):  # fixed by its own load
                first = np.asarray(dss.CktElement.CurrentsMagAng())[0:2 * term_nodes.shape[1]:2]
                if first.max(initial=0.0) > amps:
                    forced_off.add(grid.section_of[buses[0]])
        if el in lump_of:  # lumped equipment: the reference solve's power at the primary, voltage drops
            primary, members = lump_of[el]
            t = buses.index(primary)
            nc = term_nodes.shape[1]
            powers = np.asarray(dss.CktElement.Powers())[2 * nc * t:2 * nc * (t + 1)]
            section = grid.section_of[primary]
            prim_nodes = [int(p) for p in term_nodes[t] if 1 <= p <= 3]
            for k, ph in enumerate(term_nodes[t]):
                if 1 <= ph <= 3:
                    add_pq(index[(primary, int(ph))], section, powers[2 * k], powers[2 * k + 1])
            v_prim = {p: vmag.get(f"{primary}.{p}", 1.0) for p in prim_nodes}
            drops = []
            for bus in members:
                dss.Circuit.SetActiveBus(bus)
                for ph in dss.Bus.Nodes():
                    vk = vmag.get(f"{bus}.{ph}")
                    if ph >= 1 and vk is not None and vk > 0.3:
                        ref_ph = ph if ph in v_prim else prim_nodes[0]
                        drops.append((ref_ph, v_prim[ref_ph] ** 2 - vk ** 2))
            for ph in prim_nodes:
                mine = [dv for p, dv in drops if p == ph] or [0.0]
                lump_drop.setdefault(index[(primary, ph)], []).append((section, max(max(mine), 0.0),
                                                                       min(min(mine), 0.0)))
            continue
        if any(b in lumped_bus for b in buses):
            continue
        if kind == "load":
            continue  # handled below with the load data
        y = _yprim(dss)
        if y.size == 0:
            raise MILPModelError(f"{el}: OpenDSS gives no YPrim")
        if kind == "capacitor" or len(set(buses)) == 1:  # capacitors, shunt reactors
            conductors = [k for k, ph in enumerate(term_nodes[0]) if 1 <= ph <= 3]
            phs = [int(term_nodes[0][k]) for k in conductors]
            vb = base(buses[0])
            ysub = y[np.ix_(conductors, conductors)] * vb * vb * 1e3
            for a, ph in enumerate(phs):
                y_eff = sum(ysub[a, b] * np.exp(1j * (PHASE_ANGLE[q] - PHASE_ANGLE[ph])) for b, q in enumerate(phs))
                add_pq(index[(buses[0], ph)], section, 0.0, 0.0, np.real(y_eff), -np.imag(y_eff))
            continue
        # series branch between terminal 1 and terminal 2 (phase conductors 1-3 matched by number)
        nc = term_nodes.shape[1]
        t1 = [k for k in range(nc) if 1 <= term_nodes[0][k] <= 3]
        phs = [int(term_nodes[0][k]) for k in t1]
        t2 = []
        for ph in phs:
            match = [k for k in range(nc) if term_nodes[1][k] == ph]
            if not match:
                raise MILPModelError(f"{el}: terminal 2 has no conductor on phase {ph}")
            t2.append(nc + match[0])
        vb1, vb2 = base(buses[0]), base(buses[1])
        y12 = y[np.ix_(t1, t2)] * vb1 * vb2 * 1e3
        y22 = y[np.ix_(t2, t2)] * vb2 * vb2 * 1e3
        y11 = y[np.ix_(t1, t1)] * vb1 * vb1 * 1e3
        try:
            z = np.linalg.inv(-y12)
        except np.linalg.LinAlgError:
            z = np.linalg.pinv(-y12)
        ratio2 = 1.0
        if kind == "transformer":
            ratio2 = float(np.mean(np.abs(-np.diag(y12) / np.diag(y22)) ** 2))
        else:  # line charging: constant shunt injections at both ends (v ~ 1)
            for ysh, bus, conds in ((y11 + y12, buses[0], phs), (y22 + y12.T, buses[1], phs)):
                for a, ph in enumerate(conds):
                    y_eff = sum(ysh[a, b] * np.exp(1j * (PHASE_ANGLE[q] - PHASE_ANGLE[ph]))
                                for b, q in enumerate(conds))
                    add_pq(index[(bus, ph)], grid.section_of[bus], np.real(y_eff), -np.imag(y_eff))
        gamma = np.array([[ALPHA ** (PHASE_INDEX[a] - PHASE_INDEX[b]) for b in phs] for a in phs])
        m = gamma * np.conj(z)
        drop_p, drop_q = 2 * m.real, -2 * m.imag
        loss_p, loss_q = _loss_forms(z, phs)
        powers = np.asarray(dss.CktElement.Powers())
        reference_flows[el] = np.concatenate([powers[[2 * k for k in t1]], powers[[2 * k + 1 for k in t1]]])
        amps = rating(el)
        limit = amps * vb1 * lim.voltage_pu[1] if amps else None  # kVA per phase at the top of the band
        ref_kva = np.abs(reference_flows[el][:len(t1)] + 1j * reference_flows[el][len(t1):]).max(initial=0.0)
        if limit is not None and REFERENCE_MARGIN * ref_kva < limit:
            limit = None  # not even every load on (DERs over capacity) comes near it: never binding
        sec = grid.section_of[buses[0]]
        branches.append(_Branch(el, [index[(buses[0], p)] for p in phs], [index[(buses[1], p)] for p in phs],
                                phs, drop_p, drop_q, ratio2, loss_p, loss_q, limit,
                                group_of[sec] if sec in group_of else group_of[grid.section_of[buses[1]]]))

    # Loads (controlled ones; the others are disabled) outside lumps.
    vmin2 = lim.voltage_pu[0] ** 2
    for name in grid.load_names:
        dss.Loads.Name(name)
        dss.Circuit.SetActiveElement(f"load.{name}")
        bus = dss.CktElement.BusNames()[0].split(".")[0].lower()
        if bus in lumped_bus or grid.section_of[bus] not in live:
            continue
        term = [int(p) for p in dss.CktElement.NodeOrder()[:dss.CktElement.NumConductors()]]
        phs = [p for p in term if 1 <= p <= 3]
        kw, kvar, kv, model, delta = dss.Loads.kW(), dss.Loads.kvar(), dss.Loads.kV(), dss.Loads.Model(), dss.Loads.IsDelta()
        vb = base(bus)
        v_rated = kv if (not delta and len(phs) == 1) else kv / math.sqrt(3)
        rho = vb / v_rated
        if model == 2:  # constant impedance: P = P0 rho^2 v
            a, b = rho ** 2, rho ** 2
        elif model == 5:  # constant current: P = P0 rho sqrt(v), secant over [vmin^2, 1]
            slope = (1 - math.sqrt(vmin2)) / (1 - vmin2)
            a, b = rho, rho * slope
        else:  # constant power (model 1) and the rest, at rated
            a, b = 1.0, 0.0
        section = grid.section_of[bus]
        if delta and len(phs) == 2:  # one delta branch: split with the +-30 degree rotation
            x, yph = phs
            lead = yph == x % 3 + 1
            rot = {x: np.exp(-1j * np.pi / 6 if lead else 1j * np.pi / 6) / math.sqrt(3),
                   yph: np.exp(1j * np.pi / 6 if lead else -1j * np.pi / 6) / math.sqrt(3)}
            for ph in phs:  # voltage dependence on the node's own v
                s = (kw + 1j * kvar) * rot[ph]
                add_pq(index[(bus, ph)], section, (a - b) * s.real, (a - b) * s.imag, b * s.real, b * s.imag)
            continue
        share = 1.0 / len(phs)
        for ph in phs:
            p0, q0 = kw * share, kvar * share
            add_pq(index[(bus, ph)], section, (a - b) * p0, (a - b) * q0, b * p0, b * q0)

    weights = {}
    for s, kw, wt in zip(grid.load_section, grid.load_rated_kw, grid.load_weight):
        weights[int(s)] = weights.get(int(s), 0.0) + float(kw * wt)
    return Network(grid, nodes, node_section, branches, load_pq, lump_drop, group_of, groups, parent,
                   weights, forced_off, reference_flows)



# ---------------------------------------------------------------------------------------------- MILP
class RestorationMILP:
    """The MILP over a Network (or some of its islands); ``solve`` gives a breaker state, cuts
    make later solves tighter. Continuous powers are in MW/Mvar (POWER_SCALE kW) for conditioning."""

    def __init__(self, net: Network, groups: list[int] | None = None, options: dict | None = None):
        self.net = net
        self.groups = list(range(len(net.groups))) if groups is None else list(groups)
        self._build(options or {})

    def _build(self, options: dict) -> None:
        net, grid = self.net, self.net.grid
        lim = grid.spec.limits
        sc = POWER_SCALE
        m = _Model()
        self.m = m
        vmin2, vmax2 = lim.voltage_pu[0] ** 2, lim.voltage_pu[1] ** 2
        chosen = set(self.groups)
        sections = sorted(s for s, g in net.group_of_section.items() if g in chosen)
        flow_cap = (float(grid.der_kva_cap.sum()) * 1.5 + 1.0) / sc
        # energized sections: DER (core) sections always, the others follow the section tree
        self.e = {}
        for s in sections:
            fixed = s not in net.parent
            hi = 0.0 if s in net.forced_off and not fixed else 1.0
            self.e[s] = m.var(1.0 if fixed else 0.0, hi, cost=net.section_weight.get(s, 0.0), integer=not fixed)
        for s in sections:
            if s in net.parent:
                m.row({self.e[s]: 1, self.e[net.parent[s][1]]: -1}, hi=0)
        # voltages: u = VOLTAGE_SCALE (v - 1), v the squared magnitude in pu (u in [lo, hi]), and the
        # products w = u e where loads depend on voltage (McCormick, exact for binary e)
        vs = VOLTAGE_SCALE
        lo_u, hi_u = vs * (vmin2 - 1), vs * (vmax2 - 1)
        nodes = [n for n in range(len(net.nodes)) if int(net.node_section[n]) in self.e]
        self.v = {n: m.var(lo_u, hi_u) for n in nodes}
        self.w = {}

        def w_of(node):
            if node not in self.w:
                w, e, u = m.var(lo_u, hi_u), self.e[int(net.node_section[node])], self.v[node]
                m.row({w: 1, e: -lo_u}, lo=0)
                m.row({w: 1, e: -hi_u}, hi=0)
                m.row({w: 1, u: -1, e: -hi_u}, lo=-hi_u)
                m.row({w: 1, u: -1, e: -lo_u}, hi=-lo_u)
                self.w[node] = w
            return self.w[node]

        balance_p = {n: {} for n in nodes}  # in flows - out flows + generation - load = 0
        balance_q = {n: {} for n in nodes}

        def add(terms, col, coef):
            terms[col] = terms.get(col, 0.0) + coef

        for node in nodes:
            for section, p0, q0, dp, dq in net.load_pq.get(node, ()):
                e = self.e[section]  # P = p0 e + dp v e = (p0 + dp) e + dp w / VOLTAGE_SCALE
                add(balance_p[node], e, -(p0 + dp) / sc)
                add(balance_q[node], e, -(q0 + dq) / sc)
                if dp or dq:
                    add(balance_p[node], w_of(node), -dp / sc / vs)
                    add(balance_q[node], w_of(node), -dq / sc / vs)
        self.branches = [br for br in net.branches if br.group in chosen]
        self.flow_cols = {}
        for br in self.branches:
            pcols = [m.var(-flow_cap, flow_cap) for _ in br.phases]
            qcols = [m.var(-flow_cap, flow_cap) for _ in br.phases]
            self.flow_cols[br.element] = (pcols, qcols)
            for k in range(len(br.phases)):
                add(balance_p[br.i[k]], pcols[k], -1)
                add(balance_q[br.i[k]], qcols[k], -1)
                add(balance_p[br.j[k]], pcols[k], 1)
                add(balance_q[br.j[k]], qcols[k], 1)
                # Breakers need no big-M: behind an open breaker everything is de-energized (the
                # section tree), so its flow is zero and its far side just takes the near side's v.
                terms = {self.v[br.j[k]]: 1.0, self.v[br.i[k]]: -br.ratio2}  # u_j - t2 u_i + vs D x = vs (t2 - 1)
                for c in range(len(br.phases)):
                    add(terms, pcols[c], br.drop_p[k, c] * sc * vs)
                    add(terms, qcols[c], br.drop_q[k, c] * sc * vs)
                m.row(terms, vs * (br.ratio2 - 1), vs * (br.ratio2 - 1))
                if br.limit_kva is not None and br.limit_kva / sc < flow_cap:
                    lim_k = br.limit_kva / sc  # outer octagon on |S| per phase
                    for a, b, r in ((1, 0, 1), (0, 1, 1), (1, 1, math.sqrt(2)), (1, -1, math.sqrt(2))):
                        m.row({pcols[k]: a, qcols[k]: b}, -r * lim_k, r * lim_k)
        for node in nodes:  # lumped equipment: v_n - drop e_s >= vmin2 ; v_n - rise e_s <= vmax2
            for section, low, high in net.lump_drop.get(node, ()):
                if low > 0:
                    m.row({self.v[node]: 1, self.e[section]: -vs * low}, lo=lo_u)
                if high < 0:
                    m.row({self.v[node]: 1, self.e[section]: -vs * high}, hi=hi_u)
        # DERs (the engine's sharing) and island losses
        self.der_p, self.der_q, self.loss_p, self.loss_q = {}, {}, {}, {}
        nodes_of_bus: dict[str, list[int]] = {}
        for n in nodes:
            nodes_of_bus.setdefault(net.nodes[n][0], []).append(n)
        for g in self.groups:
            group = net.groups[g]
            ref = group["reference"]
            lp, lq = m.var(0, math.inf), m.var(0, math.inf)
            self.loss_p[g], self.loss_q[g] = lp, lq
            ref_nodes = nodes_of_bus[grid.spec.ders[ref].bus.split(".")[0]]
            for node in ref_nodes:  # the grid-forming source holds its bus at 1 pu
                m.row({self.v[node]: 1}, 0.0, 0.0)
                add(balance_p[node], lp, -1.0 / len(ref_nodes))
                add(balance_q[node], lq, -1.0 / len(ref_nodes))
            kw_total = sum(grid.der_kw_cap[i] for i in group["ders"])
            for i in group["ders"]:
                cap = grid.der_kw_cap[i] * (1 + lim.der_tolerance) / sc
                kva = grid.der_kva_cap[i] * (1 + lim.der_tolerance) / sc
                p, q = m.var(0, cap), m.var(-kva, kva)
                self.der_p[i], self.der_q[i] = p, q
                for k in range(KVA_SIDES):
                    a = 2 * math.pi * k / KVA_SIDES
                    m.row({p: math.cos(a), q: math.sin(a)}, hi=kva)
                bus_nodes = nodes_of_bus[grid.spec.ders[i].bus.split(".")[0]]
                if i == ref:  # the reference supplies each phase what it needs
                    pp = [m.var() for _ in bus_nodes]
                    qq = [m.var() for _ in bus_nodes]
                    m.row({p: 1, **{c: -1 for c in pp}}, 0, 0)
                    m.row({q: 1, **{c: -1 for c in qq}}, 0, 0)
                    for node, cp, cq in zip(bus_nodes, pp, qq):
                        add(balance_p[node], cp, 1)
                        add(balance_q[node], cq, 1)
                else:  # a PQ unit injects balanced power
                    for node in bus_nodes:
                        add(balance_p[node], p, 1.0 / len(bus_nodes))
                        add(balance_q[node], q, 1.0 / len(bus_nodes))
            for i in group["ders"]:  # every unit carries its kW share of the island's output
                if i != ref:
                    share = grid.der_kw_cap[i] / kw_total if kw_total > 0 else 1.0 / len(group["ders"])
                    for var in (self.der_p, self.der_q):
                        terms = {var[j]: -share for j in group["ders"]}
                        terms[var[i]] += 1
                        m.row(terms, 0, 0)
        for node in nodes:
            m.row(balance_p[node], 0, 0)
            m.row(balance_q[node], 0, 0)
        # losses: per-branch variables (branches worth modelling) summed into the island's
        self.branch_loss = {}
        sums_p = {g: {self.loss_p[g]: 1.0} for g in self.groups}
        sums_q = {g: {self.loss_q[g]: 1.0} for g in self.groups}
        for br in self.branches:
            ref = net.reference_flows[br.element]
            if ref @ br.loss_p @ ref < LOSS_FLOOR_KW and ref @ br.loss_q @ ref < LOSS_FLOOR_KW:
                continue
            lp, lq = m.var(0, math.inf), m.var(0, math.inf)
            self.branch_loss[br.element] = (br, lp, lq)
            sums_p[br.group][lp] = -1.0
            sums_q[br.group][lq] = -1.0
        self.bias_row = {}
        for g in self.groups:  # island loss = sum of branch losses + the allowance found by checks
            self.bias_row[g] = len(m.rows_lo)
            m.row(sums_p[g], 0, 0)
            m.row(sums_q[g], 0, 0)
        self.bias = {g: 0.0 for g in self.groups}
        for scale in TANGENT_SCALES:  # tangents along the reference flows (every load on), both ways
            self._add_loss_tangents({el: scale * net.reference_flows[el] for el in self.branch_loss})
        options = {**HIGHS_OPTIONS, **options}
        self.h = m.highs(options)
        self.lp = m.highs({k: v for k, v in options.items() if not k.startswith("mip_")}, relax=True)
        self.milp_solves = 0
        self.warm_up()

    def loss_shortfall(self, col: np.ndarray) -> float:
        """kW by which an island's loss variable undershoots the loss quadratic at the model's flows."""
        short = 0.0
        for g in self.groups:
            quad = 0.0
            for el, (br, _, _) in self.branch_loss.items():
                if br.group == g:
                    p, q = self.flow_cols[el]
                    x = POWER_SCALE * np.concatenate([col[p], col[q]])
                    quad += float(x @ br.loss_p @ x)
            short = max(short, quad - POWER_SCALE * col[self.loss_p[g]])
        return short

    def _flows(self, col: np.ndarray) -> dict[str, np.ndarray]:
        return {el: POWER_SCALE * np.concatenate([col[p], col[q]]) for el, (p, q) in self.flow_cols.items()}

    def warm_up(self, iterations: int = 4) -> None:
        """Kelley's cutting planes on the LP relaxation: cheap tangents where the optimum's flows are."""
        for _ in range(iterations):
            self.lp.run()
            if self.lp.getModelStatus() != highspy.HighsModelStatus.kOptimal:
                return
            col = np.asarray(self.lp.getSolution().col_value)
            if self.loss_shortfall(col) < LOSS_TOLERANCE_KW:
                return
            self._add_loss_tangents(self._flows(col), to_highs=True, col=col)

    def _add_loss_tangents(self, flows: dict[str, np.ndarray], to_highs: bool = False,
                           col: np.ndarray | None = None) -> None:
        """Branch loss >= its tangent plane at the given flows (kW): the loss is a convex quadratic.
        With a model solution ``col``, only where its loss variable undershoots by BRANCH_TANGENT_KW."""
        sc = POWER_SCALE
        for el, xhat in flows.items():
            if el not in self.branch_loss or not np.any(xhat):
                continue
            br, lp, lq = self.branch_loss[el]
            cols = self.flow_cols[el][0] + self.flow_cols[el][1]
            for mat, loss_col in ((br.loss_p, lp), (br.loss_q, lq)):
                value = float(xhat @ mat @ xhat)
                if col is not None and value - sc * col[loss_col] < BRANCH_TANGENT_KW:
                    continue
                # scaled units (MW): L' >= 2 xhat^T M x' - xhat^T M xhat / sc
                grad = 2 * mat @ xhat
                terms = {loss_col: 1.0}
                for c, coef in zip(cols, grad):
                    terms[c] = -coef
                self._row(terms, -value / sc, math.inf, to_highs)

    def _row(self, terms: dict[int, float], lo: float, hi: float, to_highs: bool) -> None:
        if to_highs:
            idx = np.array([k for k, v in terms.items() if v != 0.0], dtype=np.int32)
            val = np.array([terms[k] for k in idx])
            self.h.addRow(lo, hi, len(idx), idx, val)
            self.lp.addRow(lo, hi, len(idx), idx, val)
        else:
            self.m.row(terms, lo, hi)

    # ------------------------------------------------------------------ solve and cuts
    def solve(self, time_limit: float | None = None) -> dict | None:
        if time_limit:
            self.h.setOptionValue("time_limit", float(time_limit))
        self.h.run()
        self.milp_solves += 1
        status = self.h.getModelStatus()
        if status != highspy.HighsModelStatus.kOptimal:
            if status == highspy.HighsModelStatus.kInfeasible:
                return None
            if self.h.getInfo().primal_solution_status != 2:  # no feasible point at the limit
                raise RuntimeError(f"HiGHS stopped without a solution: {self.h.modelStatusToString(status)}")
        col = np.asarray(self.h.getSolution().col_value)
        info = self.h.getInfo()
        energized = {s for s, c in self.e.items() if col[c] > 0.5}
        # a breaker is closed exactly when the section behind it is energized
        closed = {b for s, (b, _) in self.net.parent.items() if s in energized}
        state = tuple(int(b in closed) for b in range(len(self.net.grid.breaker_names)))
        flows = self._flows(col)
        weighted = sum(self.net.section_weight.get(s, 0.0) for s in energized)
        gen = {g: POWER_SCALE * sum(col[self.der_p[i]] for i in self.net.groups[g]["ders"]) for g in self.groups}
        return {"state": state, "flows": flows, "energized": energized, "objective": weighted, "gen_kw": gen,
                "bound": float(info.mip_dual_bound), "optimal": status == highspy.HighsModelStatus.kOptimal}

    def add_cover_cut(self, sections: set[int]) -> None:
        """Not every one of these (controllable, energized) sections together."""
        cols = [self.e[s] for s in sorted(sections) if s in self.net.parent]
        self._row({c: 1.0 for c in cols}, -math.inf, len(cols) - 1, True)

    def add_no_good(self, energized: set[int]) -> None:
        """Not exactly this set of energized sections."""
        terms = {c: (-1.0 if s in energized else 1.0) for s, c in self.e.items() if s in self.net.parent}
        self._row(terms, 1 - sum(1 for s in energized if s in self.net.parent), math.inf, True)

    def add_loss_allowance(self, group: int, kw: float) -> None:
        """Raise the island's loss by ``kw`` beyond the modelled branch losses (a smaller usable capacity)."""
        self.bias[group] += kw
        value = self.bias[group] / POWER_SCALE
        self.h.changeRowBounds(self.bias_row[group], value, value)
        self.lp.changeRowBounds(self.bias_row[group], value, value)

    def add_loss_tangents(self, flows: dict[str, np.ndarray]) -> None:
        self._add_loss_tangents(flows, to_highs=True)


# ---------------------------------------------------------------------------------------------- loop
def violating_groups(net: Network, result: GridResult, energized: set[int]) -> set[int] | None:
    """Islands (groups) where the OpenDSS check failed; None when the failure has no location."""
    grid, dss = net.grid, net.grid.dss
    if "convergence" in result.violations:
        return None
    groups = set()
    for v in result.violations:
        if ":" in v:  # der_kw:pv1, der_kva:pv1
            der = grid.der_names.index(v.split(":", 1)[1])
            groups.add(net.group_of_section[grid.der_section[der]])
    lim = grid.spec.limits
    if {"voltage_low", "voltage_high"} & set(result.violations):
        vmag = np.asarray(dss.Circuit.AllBusMagPu())
        on = np.isin(grid._node_section, list(energized))
        bad = on & ((vmag < lim.voltage_pu[0]) | (vmag > lim.voltage_pu[1]))
        groups |= {net.group_of_section[s] for s in set(grid._node_section[bad].tolist())}
    if {"line_rating", "transformer_rating"} & set(result.violations):
        pct = np.asarray(dss.PDElements.AllPctNorm(False))
        over = np.zeros(len(pct), dtype=bool)
        if lim.line_rating != "ignore":
            line_pct = pct if lim.line_rating == "normal" else pct * grid._emerg_per_norm
            over |= grid._line_mask & (line_pct > 100.0)
        if lim.transformer_rating != "ignore":
            xfmr_pct = pct if lim.transformer_rating == "normal" else pct * grid._emerg_per_norm
            over |= grid._xfmr_mask & (xfmr_pct > 100.0)
        for name in np.asarray(dss.PDElements.AllNames())[over]:
            dss.Circuit.SetActiveElement(name)
            bus = dss.CktElement.BusNames()[0].split(".")[0].lower()
            if grid.section_of.get(bus) in net.group_of_section:
                groups.add(net.group_of_section[grid.section_of[bus]])
    return groups or None


def solve_milp(grid: RestorationGrid, *, max_rounds: int = 100, time_limit: float = 60.0,
               mip_rel_gap: float = 1e-4, mip_max_nodes: int = 100, net: Network | None = None) -> dict:
    """The best verified breaker state: MILP per island, OpenDSS check of the whole state, cuts, repeat.

    ``mip_max_nodes`` caps HiGHS's branch and bound per solve (deterministic, unlike a time limit);
    ``time_limit`` (seconds per solve) is only a safety net. The answer's distance to the bound is
    reported as ``milp_gap``.
    """
    start = time.perf_counter()
    net = net or read_network(grid)
    options = {"mip_rel_gap": mip_rel_gap, "mip_max_nodes": mip_max_nodes}
    models = {g: RestorationMILP(net, [g], options=options) for g in range(len(net.groups))}
    build_seconds = time.perf_counter() - start
    solve_seconds = verify_seconds = 0.0
    answers, bounds, history = {}, {}, []
    pending, best, rounds, hopeless = set(models), None, 0, False
    while pending and rounds < max_rounds:
        rounds += 1
        t = time.perf_counter()
        for g in sorted(pending):
            sol = models[g].solve(time_limit)
            if sol is None:  # not even the island's core can run: nothing is restorable
                hopeless = True
                break
            answers[g] = sol
            bounds.setdefault(g, sol["bound"])  # the first solve's bound: before any cut from a check
        solve_seconds += time.perf_counter() - t
        if hopeless:
            break
        state = tuple(max(a["state"][b] for a in answers.values()) for b in range(len(grid.breaker_names)))
        energized = set().union(*(a["energized"] for a in answers.values()))
        t = time.perf_counter()
        result = grid.evaluate_fresh(state)
        verify_seconds += time.perf_counter() - t
        history.append({"round": rounds, "weighted": sum(a["objective"] for a in answers.values()),
                        "islands_solved": sorted(pending), "violations": list(result.violations)})
        if result.feasible:
            best = result
            break
        failing = violating_groups(net, result, energized)
        pending = set(models) if failing is None else failing
        for g in pending:
            cover = answers[g]["energized"] & set(net.parent)
            if not cover:  # the island fails with none of its loads on: no state can pass
                hopeless = True
                break
            model = models[g]
            model.add_loss_tangents(answers[g]["flows"])
            model.add_cover_cut(cover)
            ders = net.groups[g]["ders"]
            if any(f"der_kw:{grid.der_names[i]}" in result.violations for i in ders):
                short = sum(result.der_kw[i] for i in ders) - answers[g]["gen_kw"][g]
                if short > 0:  # count the generation the model missed as extra island loss
                    model.add_loss_allowance(g, short + ALLOWANCE_MARGIN_KW)
        if hopeless:
            break
    if best is None:  # nothing verified: the post-outage state (no load) is the answer
        best = grid.evaluate_fresh(grid.post_outage_state)
    bound = sum(bounds.values()) if bounds and not hopeless else 0.0
    return {
        "method": "milp",
        "best": best,
        "verified": best.feasible,
        "upper_bound_weighted": bound,
        "milp_gap": (bound - best.restored_weighted) / bound if bound > 0 else 0.0,
        "milp_rounds": rounds,
        "milp_solves": sum(m.milp_solves for m in models.values()),
        "milp_build_seconds": build_seconds,
        "milp_solve_seconds": solve_seconds,
        "verify_seconds": verify_seconds,
        "milp_loss_allowance_kw": float(sum(m.bias[g] for g, m in models.items())),
        "milp_islands": len(models),
        "milp_rows": sum(m.h.getNumRow() for m in models.values()),
        "milp_cols": sum(m.h.getNumCol() for m in models.values()),
        "milp_history": history,
    }
