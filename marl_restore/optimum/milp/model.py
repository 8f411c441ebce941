"""The bound MILP of one island (HiGHS): which breaker sections to energize, the most weighted load.

Columns: a binary per controllable section (its breaker closed), each DER's kW and kvar, the
reference unit's per-phase kW and kvar. Rows: the breaker tree (a section only with its parent),
per-phase power balance with losses >= 0 and shunts at their largest injection, the engine's kW
sharing, DER kW caps and apparent-power polygons (per phase or total). Every row but the per-phase
balances is a relaxation of the OpenDSS problem; those are checked together with the rest on states
where the limits bind (docs/optimum.md, "How far rows 2 and 3 hold"); cuts from OpenDSS checks are
added with :meth:`IslandModel.add_cut`. Built once per feeder: :meth:`IslandModel.set_scenario`
changes only coefficients, bounds and costs.
"""

from __future__ import annotations

import math
import time

import highspy
import numpy as np

from .network import Network, ScenarioData

POLYGON_SIDES = 16  # outer polygon of an apparent-power disc: each side is a valid inequality
INF = highspy.kHighsInf
START_POINTS = (0.25, 0.5, 0.75, 1.0)  # tangents of the loss bound at these fractions of every section on


class IslandModel:
    def __init__(self, net: Network, index: int, data: ScenarioData, gap: float):
        self.net, self.island, self.index = net, net.islands[index], index
        self.h = highspy.Highs()
        self.h.setOptionValue("output_flag", False)
        self.h.setOptionValue("mip_rel_gap", gap)
        self.h.setOptionValue("mip_improving_solution_save", True)  # every incumbent: candidates beside the best
        # Speed only (the proof is HiGHS's dual bound either way): a one-solution heuristic pool and no
        # restarts took the per-scenario mean on 20 IEEE123 test scenarios from 5.85 s to 4.19 s (docs/optimum.md).
        self.h.setOptionValue("mip_pool_soft_limit", 1)
        self.h.setOptionValue("mip_allow_restart", False)
        self.h.changeObjectiveSense(highspy.ObjSense.kMaximize)
        self.e = {s: self._col(0.0, 1.0, integer=True) for s in self.island.sections}
        self._der_columns()
        self._tree_rows()
        self._balance_rows()
        self._der_rows()
        self._loss_rows()
        self.cuts: list[tuple[dict[int, float], float]] = []  # (section -> coefficient, lower bound)
        self.tangent_points: list[dict[int, float]] = []  # section -> value; this scenario's candidates
        self.dynamic_rows = 0  # cuts and tangents, the last rows of the model
        self.solve_seconds = 0.0
        self.set_scenario(data)

    # ------------------------------------------------------------------ building
    def _col(self, lo: float, hi: float, integer: bool = False) -> int:
        self.h.addVar(lo, hi)
        col = self.h.getNumCol() - 1
        if integer:
            self.h.changeColIntegrality(col, highspy.HighsVarType.kInteger)
        return col

    def _row(self, terms: dict[int, float], lo: float, hi: float) -> int:
        idx = np.array(list(terms), dtype=np.int32)
        self.h.addRow(lo, hi, len(idx), idx, np.array([terms[i] for i in idx], dtype=float))
        return self.h.getNumRow() - 1

    def _der_columns(self) -> None:
        grid, isl = self.net.grid, self.island
        self.p = {i: self._col(0.0, INF) for i in isl.ders}
        self.q = {i: self._col(-INF, INF) for i in isl.ders}
        nodes = grid.der_nodes[isl.reference]
        self.ref_p = {ph: self._col(-INF, INF) for ph in nodes}
        self.ref_q = {ph: self._col(-INF, INF) for ph in nodes}
        self._row({self.p[isl.reference]: 1.0, **{c: -1.0 for c in self.ref_p.values()}}, 0.0, 0.0)
        self._row({self.q[isl.reference]: 1.0, **{c: -1.0 for c in self.ref_q.values()}}, 0.0, 0.0)

    def _tree_rows(self) -> None:
        self.tree_rows = {}  # section -> its row e_s - e_parent <= 0
        for s in self.island.sections:
            parent = self.island.parent[s]
            if parent in self.e:
                self.tree_rows[s] = self._row({self.e[s]: 1.0, self.e[parent]: -1.0}, -INF, 0.0)

    def _injection(self, phase: int, kind: str) -> dict[int, float]:
        """Columns injecting on ``phase``: the reference's own phase column, a PQ unit's even share."""
        grid, isl = self.net.grid, self.island
        ref = self.ref_p if kind == "p" else self.ref_q
        total = self.p if kind == "p" else self.q
        terms = {ref[phase]: 1.0} if phase in ref else {}
        for i in isl.ders:
            if i != isl.reference and phase in grid.der_nodes[i]:
                terms[total[i]] = 1.0 / len(grid.der_nodes[i])
        return terms

    def _balance_rows(self) -> None:
        """Per phase: injection - sum(demand_s e_s) >= core demand (losses >= 0); coefficients per scenario."""
        self.balance = {}
        for kind in ("p", "q"):
            for phase in (1, 2, 3):
                self.balance[kind, phase] = self._row(self._injection(phase, kind), -INF, INF)

    def _der_rows(self) -> None:
        """kW sharing of the engine (each unit its kW-rating share of the island's output, set per
        scenario) and apparent-power polygons (radius per scenario: the rows are normalised to 1)."""
        grid, isl = self.net.grid, self.island
        self.share_rows = {i: (self._row({self.p[i]: 1.0}, 0.0, 0.0), self._row({self.q[i]: 1.0}, 0.0, 0.0))
                           for i in isl.ders if i != isl.reference}
        self.polygons: dict[int, list[tuple[int, list[int]]]] = {}  # DER -> (row, its columns)
        angles = [2 * math.pi * k / POLYGON_SIDES for k in range(POLYGON_SIDES)]
        for i in isl.ders:
            if grid.spec.limits.der_rating == "per_phase":
                pairs = ([(self.ref_p[ph], self.ref_q[ph]) for ph in self.ref_p] if i == isl.reference
                         else [(self.p[i], self.q[i])])
            else:
                pairs = [(self.p[i], self.q[i])]
            self.polygons[i] = [(self._row({cp: math.cos(a), cq: math.sin(a)}, -INF, INF), [cp, cq])
                                for cp, cq in pairs for a in angles]

    def _loss_rows(self) -> None:
        """Three-phase balance with a loss lower bound (docs/optimum.md, "Loss bound"): total DER kW
        - demand - loss_p >= core demand, the same in kvar with loss_q; loss_p and loss_q lie above
        tangents of the convex quadratic bound of the island's series losses (added per scenario)."""
        isl = self.island
        self.loss_p, self.loss_q = self._col(0.0, INF), self._col(0.0, INF)
        self.total = {}
        for kind, cols, loss in (("p", self.p, self.loss_p), ("q", self.q, self.loss_q)):
            self.total[kind] = self._row({**{cols[i]: 1.0 for i in isl.ders}, loss: -1.0}, -INF, INF)
        groups = self.net.losses[self.index] if self.net.losses else None
        self.groups = groups if groups is not None and len(groups.start) else None
        if self.groups is not None:
            column = {s: k for k, s in enumerate(isl.sections)}
            sec = self.net.grid.load_section[groups.order]
            self._load_col = np.array([column.get(int(s), len(isl.sections)) for s in sec], dtype=np.int64)

    def _flows(self) -> tuple[np.ndarray, np.ndarray]:
        """Per loss group: (coefficient of each section's e_s, constant from the core) in its flow."""
        g, n = self.groups, len(self.island.sections)
        m = np.zeros((len(g.order) + 1, n + 1))
        m[np.arange(1, len(g.order) + 1), self._load_col] = self.data.load_kw[g.order]
        m = np.cumsum(m, axis=0)
        flow = m[g.end] - m[g.start]
        return flow[:, :n], flow[:, n]

    def tangents(self, point: dict[int, float]) -> list[tuple[dict[int, float], float]]:
        """loss >= psi(e0) + grad psi(e0) (e - e0) at e0 = ``point``, for kW (r) and kvar (x): a
        tangent of a convex function lies below it everywhere, so every state keeps its real losses.
        Rows as (column -> coefficient, lower bound)."""
        coef, const = self._flow_coef
        e0 = np.array([point.get(s, 0.0) for s in self.island.sections])
        x0 = coef @ e0 + const
        rows = []
        for loss, a in ((self.loss_p, self.groups.r), (self.loss_q, self.groups.x)):
            slope = (2 * a * x0) @ coef
            rhs = float((a * (2 * x0 * const - x0 * x0)).sum())
            terms = {self.e[s]: -float(v) for s, v in zip(self.island.sections, slope) if v > 1e-12}
            rows.append(({loss: 1.0, **terms}, rhs))
        return rows

    def _tangent_rows(self, point: dict[int, float]) -> list[tuple[dict[int, float], float]]:
        rows = self.tangents(point)
        for terms, lower in rows:
            self._row(terms, lower, INF)
            self.dynamic_rows += 1
        return rows

    def loss_bound(self, on: set[int]) -> float:
        """psi of a state: the kW the island's series losses take at least."""
        if self.groups is None:
            return 0.0
        coef, const = self._flow_coef
        x = coef @ np.array([1.0 if s in on else 0.0 for s in self.island.sections]) + const
        return float((self.groups.r * x * x).sum())

    def add_tangent(self, on: set[int]) -> list[tuple[dict[int, float], float]]:
        """The loss tangents at the state ``on`` (rows over columns, as added; none without loss groups)."""
        if self.groups is None:
            return []
        point = {s: 1.0 for s in on}
        self.tangent_points.append(point)
        return self._tangent_rows(point)

    # ------------------------------------------------------------------ per scenario
    def set_scenario(self, data: ScenarioData) -> None:
        """Costs, demand coefficients, DER limits and out-of-service sections of ``data``."""
        h, isl, grid = self.h, self.island, self.net.grid
        self.data = data
        self.solve_seconds = 0.0
        if self.dynamic_rows:  # cuts hold for the scenario that earned them only; so the model is a
            n, k = h.getNumRow(), self.dynamic_rows  # fresh build's, tangents start from START_POINTS again
            h.deleteRows(k, np.arange(n - k, n, dtype=np.int32))
            self.cuts, self.tangent_points, self.dynamic_rows = [], [], 0
        for s, c in self.e.items():
            h.changeColCost(c, float(data.weight[s]))
            h.changeColBounds(c, 0.0, 0.0 if s in data.forbidden else 1.0)
        for (kind, phase), row in self.balance.items():
            demand = data.demand_p if kind == "p" else data.demand_q
            for s, c in self.e.items():
                h.changeCoeff(row, c, -float(demand[s, phase - 1]))
            h.changeRowBounds(row, float(sum(demand[s, phase - 1] for s in isl.core)), INF)
        for kind, row in self.total.items():  # plus the transformers' core kW / kvar (network.py)
            core = self.net.core_loss[:, 0 if kind == "p" else 1]
            demand = (data.demand_p if kind == "p" else data.demand_q).sum(axis=1) + core
            for s, c in self.e.items():
                h.changeCoeff(row, c, -float(demand[s]))
            h.changeRowBounds(row, float(sum(demand[s] for s in isl.core)), INF)
        if self.groups is not None:
            self._flow_coef = self._flows()
            allowed = [s for s in isl.sections if s not in data.forbidden]
            for point in [{s: f for s in allowed} for f in START_POINTS]:
                self._tangent_rows(point)
        for i in isl.ders:
            h.changeColBounds(self.p[i], 0.0, float(data.der_kw[i]))
        caps = grid.der_kw_cap[isl.ders]
        shares = caps / caps.sum() if caps.sum() > 0 else np.full(len(isl.ders), 1.0 / len(isl.ders))
        share_of = dict(zip(isl.ders, shares.tolist()))
        for i, rows in self.share_rows.items():  # x_i - share_i x sum_j x_j = 0, for kW and kvar
            for row, cols in zip(rows, (self.p, self.q)):
                for j in isl.ders:
                    h.changeCoeff(row, cols[j], (1.0 if j == i else 0.0) - share_of[i])
        per_phase = grid.spec.limits.der_rating == "per_phase"
        for i, rows in self.polygons.items():
            pq_unit = i != isl.reference
            if not per_phase:
                radius = data.der_kva[i]
            elif pq_unit:  # its three-phase (P, Q): phases x the per-phase bound
                radius = data.der_phase_kva[i] * len(grid.der_nodes[i])
            else:
                radius = data.der_source_phase_kva[i]
            for row, _ in rows:
                h.changeRowBounds(row, -INF, float(radius))

    # ------------------------------------------------------------------ solve and cuts
    def solve(self, time_limit: float, start: set[int] | None = None) -> tuple[set[int] | None, float, float] | None:
        """(energized controllable sections, objective, dual bound), or None when infeasible; the
        sections are None when the time limit ended before HiGHS found any (the bound is then HiGHS's
        dual bound, at most every section's weight). ``start``:
        sections of an OpenDSS-feasible state, HiGHS's first incumbent (it completes the continuous
        columns; a start that breaks a row is dropped by HiGHS). ``pool`` then holds every incumbent
        HiGHS found on the way, best last."""
        self.h.setOptionValue("time_limit", max(float(time_limit), 0.0))  # 0: HiGHS stops at once
        if start is not None:
            cols = np.array(list(self.e.values()), dtype=np.int32)
            self.h.setSolution(len(cols), cols, np.array([float(s in start) for s in self.e]))
        start = time.perf_counter()
        self.h.run()
        self.solve_seconds += time.perf_counter() - start
        status = self.h.getModelStatus()
        if status == highspy.HighsModelStatus.kInfeasible:
            return None
        info = self.h.getInfo()
        if info.primal_solution_status != 2:  # the time limit came before any incumbent: a bound only
            self.pool = []
            return None, -INF, min(float(info.mip_dual_bound), self.everything())
        col = np.asarray(self.h.getSolution().col_value)
        on = {s for s, c in self.e.items() if col[c] > 0.5}
        self.pool = [{s for s, c in self.e.items() if x.col_value[c] > 0.5} for x in self.h.getSavedMipSolutions()]
        self.last_loss = float(col[self.loss_p])
        value = float(sum(self.data.weight[s] for s in on))
        return on, value, max(float(info.mip_dual_bound), value)

    def admits(self, on: set[int]) -> bool:
        """Whether this scenario's rows (cuts and tangents included) admit the island state ``on``: the
        model with every section column fixed to it (an LP). Every OpenDSS-feasible state must pass
        (tests/optimum/test_milp_rows.py)."""
        return self.completion(on) is not None

    def completion(self, on: set[int]) -> np.ndarray | None:
        """Every column's value in a solution of the rows with the section columns fixed to ``on`` (an
        LP: the continuous columns completed), or None when the rows admit no such solution."""
        h, cols = self.h, list(self.e.items())
        for s, c in cols:
            h.changeColBounds(c, float(s in on), float(s in on))
        h.setOptionValue("time_limit", INF)
        h.run()
        infeasible = h.getModelStatus() == highspy.HighsModelStatus.kInfeasible
        values = None if infeasible else np.asarray(h.getSolution().col_value, dtype=float)
        for s, c in cols:
            h.changeColBounds(c, 0.0, 0.0 if s in self.data.forbidden else 1.0)
        return values

    def everything(self) -> float:
        """The trivial bound: every section that may close energized."""
        return float(sum(self.data.weight[s] for s in self.e if s not in self.data.forbidden))

    def add_cut(self, terms: dict[int, float], lower: float) -> None:
        """sum(coef x e_s) >= lower over sections (cover and no-good cuts, solve.py)."""
        self.cuts.append((terms, lower))
        self._row({self.e[s]: v for s, v in terms.items()}, lower, INF)
        self.dynamic_rows += 1

    def satisfies_cuts(self, on: set[int]) -> bool:
        return all(sum(v for s, v in terms.items() if s in on) >= lower - 1e-9 for terms, lower in self.cuts)

