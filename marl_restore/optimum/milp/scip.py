"""One branch-and-cut tree per island (SCIP through PySCIPOpt), the OpenDSS check a lazy constraint.

The SCIP model is the island's HiGHS model as it stands for the active scenario (``IslandModel``: the
same columns in the same order, the same rows, read from its LP), so the relaxation is the HiGHS
loop's. What differs is the search: one tree instead of a fresh solve per round. A constraint handler
(:class:`OpenDSSCheck`) checks every integer candidate SCIP meets in OpenDSS:

- ``conscheck``: a solution SCIP wants to accept (a heuristic's, or the LP's at a node) passes only
  when its island state passes OpenDSS; a failing one is remembered, and its cuts added at the next
  enforcement (they hold globally);
- ``consenfolp`` / ``consenfops``: the LP (or pseudo) solution being enforced is checked (that
  solution, never the incumbent); a failing one earns the HiGHS loop's cuts (cover or no-good,
  ``solve.cuts_for``) and a loss tangent where its loss column sits below the loss bound, added as
  global constraints; one that passes is offered to the answer search. A failing one is repaired by
  the answer search only while the answer lags more than ``REPAIR_GAP`` behind it, and a better
  answer becomes SCIP's incumbent;
- ``conslock``: every section column is locked both ways, and dual reductions are off besides (with
  them on, presolve cut off a feasible optimum: ``_params``), so nothing fixes a section on the
  strength of rows that do not see the OpenDSS limits.

The warm start (``start``, checked by the answer search) is each tree's first incumbent, its
continuous columns completed by an LP on the HiGHS model. SCIP's own primal heuristics are off.
The bound is SCIP's dual bound: every OpenDSS-feasible state satisfies the rows and the cuts, and the
handler accepts it, so it stays in SCIP's feasible set (docs/optimum.md).
"""

from __future__ import annotations

import time

import highspy
import numpy as np
from pyscipopt import SCIP_PARAMSETTING, SCIP_RESULT, Conshdlr, Model, quicksum
from pyscipopt.scip import ExprCons

from .model import IslandModel
from .network import Network
from .solve import HIGHS_GAP_SHARE, cuts_for, island_state, no_good

TANGENT_TOL = 1e-6  # kW, as the HiGHS loop's (solve.py)
INTEGRAL = 1e-6
# A failing candidate is repaired (solve.AnswerSearch.repair) only while the answer lies this far below
# it: near the end the tree's own candidates do better (IEEE8500 test scenarios 0 and 2 at 60 s, repair
# every time: 5489.94 and 6036.73; never: 5490.27 and 6037.34), far from it the tree alone can miss a
# good answer for long (IEEE8500 test scenario 2 with dual reductions off, never: 6028.78 after 60 s)
REPAIR_GAP = 5e-3


class OpenDSSCheck(Conshdlr):
    """The OpenDSS limits of one island as a lazy constraint on its section columns."""

    def __init__(self, tree: "IslandTree"):
        self.tree = tree

    def _on(self, solution) -> set[int] | None:
        """Energized sections of ``solution`` (None: the LP or pseudo solution being enforced); None
        when a section column is fractional (the integrality handler, ahead of this one, branches)."""
        t = self.tree
        values = [t.scip.getSolVal(solution, t.vars[c]) for c in t.section_cols]
        if any(abs(v - round(v)) > INTEGRAL for v in values):
            return None
        return {s for s, v in zip(t.sections, values) if v > 0.5}

    def conscheck(self, constraints, solution, checkintegrality, checklprows, printreason, completely):
        on = self._on(solution)
        if on is None or not self.tree.radial(on):  # the integrality or tree rows reject it (checked after)
            return {"result": SCIP_RESULT.FEASIBLE}
        if self.tree.passes(on):
            self.tree.search.offer(on)  # the answer search stays at least SCIP's incumbent
            return {"result": SCIP_RESULT.FEASIBLE}
        self.tree.pending.append(on)
        return {"result": SCIP_RESULT.INFEASIBLE}

    def consenfolp(self, constraints, nusefulconss, solinfeasible):
        return {"result": self.tree.enforce(self._on(None), lp=True)}

    def consenfops(self, constraints, nusefulconss, solinfeasible, objinfeasible):
        return {"result": self.tree.enforce(self._on(None), lp=False)}

    def conslock(self, constraint, locktype, nlockspos, nlocksneg):
        scip, both = self.tree.scip, nlockspos + nlocksneg
        transformed = scip.getStage() >= 2  # SCIP_STAGE_TRANSFORMING: the transformed constraint's variables
        for c in self.tree.section_cols:
            var = scip.getTransformedVar(self.tree.vars[c]) if transformed else self.tree.vars[c]
            scip.addVarLocksType(var, locktype, both, both)


class IslandTree:
    """SCIP's branch-and-cut for island ``k`` of the active scenario, built from ``model``'s rows."""

    def __init__(self, net: Network, k: int, model: IslandModel, search, gap: float):
        self.net, self.k, self.model, self.search = net, k, model, search
        self.sections = list(model.e)
        self.section_cols = [model.e[s] for s in self.sections]
        self.pending: list[set[int]] = []
        self.cuts = {"cover": 0, "no_good": 0}
        self.checks = self.tangents = self.injected = self.repairs = 0
        self.solve_seconds = 0.0
        self.scip = Model()
        self.scip.hideOutput()
        self._build()
        self._params(gap)
        self.handler = OpenDSSCheck(self)
        self.scip.includeConshdlr(self.handler, "opendss", "OpenDSS limits of an island state", enfopriority=-10,
                                  chckpriority=-10, eagerfreq=-1, needscons=True)
        self.scip.addPyCons(self.scip.createCons(self.handler, "opendss", initial=False, separate=False,
                                                 propagate=False))

    def _build(self) -> None:
        """Columns and rows of the HiGHS model, in its order (costs maximized)."""
        lp = self.model.h.getLp()
        integer = list(lp.integrality_) or [highspy.HighsVarType.kContinuous] * lp.num_col_
        inf = highspy.kHighsInf
        bound = lambda x: None if abs(x) >= inf else float(x)  # noqa: E731
        self.vars = [self.scip.addVar(f"x{j}", vtype="I" if integer[j] == highspy.HighsVarType.kInteger else "C",
                                      lb=bound(lo), ub=bound(hi), obj=float(c))
                     for j, (lo, hi, c) in enumerate(zip(lp.col_lower_, lp.col_upper_, lp.col_cost_))]
        self.scip.setMaximize()
        a = lp.a_matrix_
        start, index, value = np.asarray(a.start_), np.asarray(a.index_), np.asarray(a.value_)
        rows: list[dict[int, float]] = [{} for _ in range(lp.num_row_)]
        for j in range(lp.num_col_):  # column-wise storage
            for r, v in zip(index[start[j]:start[j + 1]], value[start[j]:start[j + 1]]):
                rows[r][j] = float(v)
        for terms, lo, hi in zip(rows, lp.row_lower_, lp.row_upper_):
            self.add_row(terms, bound(lo), bound(hi))

    def _params(self, gap: float) -> None:
        s = self.scip
        s.setRealParam("limits/gap", gap)
        # No dual reductions: with them on (the locks above notwithstanding) presolve cut off the optimum
        # of IEEE8500 test scenario 9 (bound 7254.17, HiGHS's feasible answer 7278.71); off, or with
        # presolve off, SCIP proves 7278.71. Primal reductions hold whatever the handler forbids.
        s.setBoolParam("misc/allowstrongdualreds", False)
        s.setBoolParam("misc/allowweakdualreds", False)
        # cuts added in the tree are linear constraints: separated at every node, so their rows reach
        # the LP where they are violated (by default only at the root)
        s.setIntParam("constraints/linear/sepafreq", 1)
        # best bound first, no plunging: each candidate checked is the best of the relaxation so far, as in
        # the HiGHS loop's rounds (IEEE8500 test scenario 6 at 60 s: bound 5720.54 against 6213.13)
        s.setIntParam("nodeselection/bfs/stdpriority", 1000000)
        s.setIntParam("nodeselection/bfs/maxplungedepth", 0)
        s.setIntParam("misc/usesymmetry", 0)  # symmetry handling cannot see the OpenDSS constraint
        s.setIntParam("constraints/components/maxprerounds", 0)  # nor can the component split
        s.setIntParam("constraints/components/propfreq", -1)
        # SCIP's own heuristics off: each solution they offer costs an OpenDSS check, and most fail
        # (IEEE123 test scenario 3: 9.1 s with FAST, 13.1 s with DEFAULT, 4.3 s with OFF)
        s.setHeuristics(SCIP_PARAMSETTING.OFF)

    def add_row(self, terms: dict[int, float], lo: float | None, hi: float | None, name: str = "") -> None:
        expr = quicksum(v * self.vars[j] for j, v in terms.items())
        self.scip.addCons(ExprCons(expr, lhs=lo, rhs=hi), name=name)

    # ------------------------------------------------------------------ the OpenDSS check
    def radial(self, on: set[int]) -> bool:
        """Every section of ``on`` hangs off the core through sections of ``on`` (the tree rows)."""
        isl = self.net.islands[self.k]
        return all(isl.parent[s] in on or isl.parent[s] in isl.core for s in on)

    def passes(self, on: set[int]) -> bool:
        return self.search.feasible(on)

    def _cut(self, on: set[int]) -> bool:
        """Add the cuts a failed island state earns (HiGHS model too, for the final checks); whether any."""
        grid = self.net.grid
        cuts, kind = cuts_for(self.net, self.k, on, grid.explain(island_state(self.net, self.k, on)))
        if not cuts:  # a failed state with no named violation: it alone is off
            cuts, kind = [no_good(self.net.islands[self.k], on)], "no_good"
        for terms, lower in cuts:
            self.model.add_cut(terms, lower)
            self.add_row({self.model.e[s]: v for s, v in terms.items()}, lower, None)
        self.cuts[kind] += len(cuts)
        return True

    def enforce(self, on: set[int] | None, lp: bool):
        """The result of enforcing the solution at hand (its sections ``on``)."""
        added = False
        for other in self.pending:  # failures conscheck saw: their cuts hold globally
            if self.model.satisfies_cuts(other):
                added |= self._cut(other)
        self.pending.clear()
        if on is None:
            return SCIP_RESULT.CONSADDED if added else SCIP_RESULT.INFEASIBLE
        if not self.radial(on):  # a pseudo solution breaking a tree row: the linear rows (enforced after) reject it
            return SCIP_RESULT.CONSADDED if added else SCIP_RESULT.FEASIBLE
        self.checks += 1
        if self.passes(on):
            self.search.offer(on)
            return SCIP_RESULT.CONSADDED if added else SCIP_RESULT.FEASIBLE
        if not self.model.satisfies_cuts(on):
            # a cut of its own is in the model but not in this LP yet: no new constraint, so no CONSADDED
            # (SCIP would re-solve the same LP for ever); INFEASIBLE makes it branch (or cut the node off
            # once every section is fixed), which the cut, a valid constraint, allows
            return SCIP_RESULT.CONSADDED if added else SCIP_RESULT.INFEASIBLE
        self._cut(on)
        if lp and self.model.loss_bound(on) > self._loss_value() + TANGENT_TOL:
            for terms, lower in self.model.add_tangent(on):
                self.add_row(terms, lower, None)
            self.tangents += 1
        if self.search.weight(on) - self.search.value > REPAIR_GAP * self.search.weight(on):
            before = self.search.value  # the answer lags far behind: the answer search's repair
            self.search.repair(on)
            if self.search.value > before + 1e-9:
                self.repairs += 1
                self.inject(self.search.best)
        return SCIP_RESULT.CONSADDED

    def _loss_value(self) -> float:
        return self.scip.getSolVal(None, self.vars[self.model.loss_p])

    def inject(self, on: set[int]) -> bool:
        """An OpenDSS-feasible island state as SCIP's solution, its continuous columns completed by an
        LP on the HiGHS model; whether SCIP took it."""
        solving = self.scip.getStage() >= 3  # SCIP_STAGE_TRANSFORMED: a tree exists
        if solving and self.search.weight(on) <= self.scip.getPrimalbound() + 1e-9:
            return False  # no better than SCIP's incumbent (reduced-cost fixings may exclude it)
        values = self.model.completion(on)
        if values is None:
            return False
        values[self.section_cols] = [float(s in on) for s in self.sections]
        sol = self.scip.createOrigSol()  # original space: presolve's aggregations do not get in the way
        for var, x in zip(self.vars, values):
            self.scip.setSolVal(sol, var, float(x))
        kept = self.scip.trySol(sol, printreason=False) if solving else self.scip.addSol(sol)
        self.injected += bool(kept)
        return bool(kept)

    # ------------------------------------------------------------------ solve
    def solve(self, seconds: float) -> dict:
        """Run (or resume) the tree for at most ``seconds``: the dual bound and SCIP's status."""
        # SCIP's clock runs on across resumed solves: the limit is its total
        self.scip.setRealParam("limits/time", self.scip.getSolvingTime() + max(float(seconds), 1e-3))
        begin = time.perf_counter()
        self.scip.optimize()
        self.solve_seconds += time.perf_counter() - begin
        status = self.scip.getStatus()
        if status == "infeasible":
            return {"status": status, "bound": None}
        bound = min(float(self.scip.getDualbound()), self.model.everything())
        if self.scip.getNSols():
            best = self.scip.getBestSol()
            self.search.offer({s for s, c in zip(self.sections, self.section_cols)
                               if self.scip.getSolVal(best, self.vars[c]) > 0.5})
        return {"status": status, "bound": bound}

    def nodes(self) -> int:
        return int(self.scip.getNNodes())


def scip_loop(net: Network, models: list[IslandModel], searches: list, gap: float, deadline: float) -> dict:
    """Each island's tree with a fair share of the time left, then the open ones resumed with the rest.
    SCIP stops at ``HIGHS_GAP_SHARE x gap`` of its own (relative to the smaller of its bounds), which
    implies the island rule ``bound - answer <= gap x bound``. The islands' bounds (SCIP dual bounds),
    open islands, the counts."""
    trees = [IslandTree(net, k, m, s, HIGHS_GAP_SHARE * gap) for k, (m, s) in enumerate(zip(models, searches))]
    for tree in trees:  # the warm start (the answer search's seed) as each tree's first incumbent
        if tree.search.best:
            tree.inject(tree.search.best)
    bounds = {k: m.everything() for k, m in enumerate(models)}
    open_ = set(range(len(trees)))
    for _ in range(2):
        queue = sorted(open_)
        for i, k in enumerate(queue):
            left = deadline - time.perf_counter()
            if left <= 0:
                break
            out = trees[k].solve(left / (len(queue) - i))
            bounds[k] = searches[k].value if out["bound"] is None else min(bounds[k], out["bound"])
            if bounds[k] - searches[k].value <= gap * max(bounds[k], 1e-9):
                open_.discard(k)
    cuts = {kind: sum(t.cuts[kind] for t in trees) for kind in ("cover", "no_good")}
    return {"bounds": bounds, "open": open_, "cuts": cuts, "rounds": sum(t.checks for t in trees),
            "nodes": sum(t.nodes() for t in trees), "tangents": sum(t.tangents for t in trees),
            "injected": sum(t.injected for t in trees), "repairs": sum(t.repairs for t in trees),
            "solve_seconds": sum(t.solve_seconds for t in trees)}
