"""The proof loop: bound MILP per island, OpenDSS check of its candidate, cuts; an answer search beside.

Per island (islands fixed by the ties are electrically independent): solve the island's MILP; check
its candidate (that island's breakers closed, every other breaker open) in OpenDSS; if it fails, add
a cut (a cover cut where every violated limit is monotone in added load, a no-good cut on the exact
island state otherwise, docs/optimum.md) and repair the candidate into the best OpenDSS-feasible
state the answer search finds. Every other incumbent HiGHS met on the way that beats the answer is
checked and cut (or kept) the same way, so a round earns several cuts. An island is proven when its bound minus its answer is within ``gap``
of its bound. The bound is the MILP's dual bound: valid for OpenDSS as long as every row is a
relaxation (the per-phase balances together with the rest: docs/optimum.md) and every cut removes
only infeasible states.
"""

from __future__ import annotations

import time

from ...grid import RestorationGrid
from .model import IslandModel
from .network import Island, Network, read_network

# More load never lowers a DER's kW or kVA (docs/optimum.md). Not a phase current: adding load on one
# phase can lower another phase's current (IEEE123 networked, test scenario 0 of the random
# distribution: a state fails der_phase:pv1 and a superset of it passes), so those earn no-good cuts.
MONOTONE_DER = ("der_kw:", "der_kva:")
THERMAL = ("line_rating", "transformer_rating")
TANGENT_TOL = 1e-6  # kW: a candidate's loss column this far below its loss bound earns a tangent
# HiGHS's own stop (bound - incumbent <= this x gap x incumbent) leaves a margin under the island's
# proof rule (bound - answer <= gap x bound) once its incumbent passes OpenDSS: a looser HiGHS gap is
# fewer nodes per round (0.5 cost 30 % more nodes than 0.9 on dumped IEEE123 round models)
HIGHS_GAP_SHARE = 0.9


def island_state(net: Network, k: int, on: set[int]) -> tuple[int, ...]:
    """The breaker state closing island ``k``'s breakers in front of ``on``, every other breaker open."""
    closed = {net.islands[k].breaker[s] for s in on}
    return tuple(int(b in closed) for b in range(len(net.grid.breaker_names)))


def leaves(island: Island, on: set[int]) -> set[int]:
    """Sections of ``on`` with no child in ``on``: all of them on is the same as all of ``on`` on."""
    return {s for s in on if not set(island.children(s)) & on}


def cover(island: Island, on: set[int]) -> tuple[dict[int, float], float]:
    """Not every leaf of ``on`` together: sum(e_s) <= |L| - 1, written as sum(-e_s) >= 1 - |L|."""
    tips = leaves(island, on)
    return {s: -1.0 for s in tips}, 1.0 - len(tips)


def no_good(island: Island, on: set[int]) -> tuple[dict[int, float], float]:
    """Not exactly this island state: at least one section differs."""
    return {s: (-1.0 if s in on else 1.0) for s in island.sections}, 1.0 - len(on)


def cuts_for(net: Network, k: int, on: set[int], violations: list[dict]) -> tuple[list, str]:
    """The cuts a failed island state earns, and their kind (cover or no_good)."""
    island, grid = net.islands[k], net.grid
    behind = {e.lower(): far for e, (_, far) in zip(grid.breaker_elements, grid.breaker_sections)}
    covers, other = [], False
    for v in violations:
        limit, element = v["limit"], (v["element"] or "").lower()
        if limit.startswith(MONOTONE_DER):
            covers.append(cover(island, on))
        elif limit in THERMAL and (behind.get(element) in on or v["section"] in on):
            # radial: the element feeds only its own subtree, whose demand more load only raises
            top = behind.get(element, v["section"])
            covers.append(cover(island, on & island.subtree(top)))
        elif limit in THERMAL and len(island.ders) == 1 and on:
            covers.append(cover(island, on))  # a core element fed from one DER
        else:
            other = True
    covers = [c for c in covers if c[0]]
    if covers:
        return list({tuple(sorted(t.items())): (t, lo) for t, lo in covers}.values()), "cover"
    return ([no_good(island, on)] if other or not on else []), "no_good"


class AnswerSearch:
    """Best OpenDSS-feasible state per island, kept apart from the bound: greedy repair of a failed
    candidate (drop its cheapest leaf until it passes), then greedy growth (add the heaviest section
    that keeps it feasible until none does)."""

    def __init__(self, net: Network, model: IslandModel, k: int):
        self.net, self.model, self.k, self.island = net, model, k, net.islands[k]
        self.best: set[int] = set()
        self.value = 0.0

    def feasible(self, on: set[int]) -> bool:
        return self.net.grid.is_feasible(island_state(self.net, self.k, on))

    def weight(self, on: set[int]) -> float:
        return float(sum(self.model.data.weight[s] for s in on))

    def seed(self, state) -> None:
        """A warm start: this island's part of an OpenDSS-feasible breaker state (sections whose
        breaker path from the core is closed), kept when it passes the check here too."""
        on: set[int] = set()
        for s in self.island.sections:  # parents before children
            if state[self.island.breaker[s]] and (self.island.parent[s] in on or self.island.parent[s] in self.island.core):
                on.add(s)
        if self.feasible(on):
            self.offer(on)

    def offer(self, on: set[int]) -> None:
        """A feasible state: kept when it beats the best."""
        if self.weight(on) > self.value + 1e-9:
            self.best, self.value = set(on), self.weight(on)

    def repair(self, on: set[int]) -> None:
        on = set(on)
        w = self.model.data.weight
        while on and not self.feasible(on):
            on.remove(min(leaves(self.island, on), key=lambda s: (w[s], s)))
        self.offer(self.grow(on))

    def grow(self, on: set[int]) -> set[int]:
        isl, data = self.island, self.model.data
        while True:
            options = sorted((s for s in isl.sections if s not in on and s not in data.forbidden
                              and data.weight[s] > 0 and (isl.parent[s] in on or isl.parent[s] in isl.core)),
                             key=lambda s: (-data.weight[s], s))
            added = next((s for s in options if self.feasible(on | {s})), None)
            if added is None:
                return on
            on = on | {added}


def _check(net: Network, k: int, model: IslandModel, on: set[int]) -> str | None:
    """Add the cuts a failed island state earns; their kind, None when it earned none."""
    cuts, kind = cuts_for(net, k, on, net.grid.explain(island_state(net, k, on)))
    for terms, lower in cuts:
        model.add_cut(terms, lower)
    return kind if cuts else None


def _round(net: Network, k: int, model: IslandModel, search: AnswerSearch, deadline: float,
           warm: bool) -> dict | None:
    """One MILP solve and check of island ``k``; None when its model is infeasible. ``warm``: the
    answer so far is HiGHS's first incumbent."""
    found = model.solve(deadline - time.perf_counter(), search.best if warm else None)
    if found is None:
        return None
    on, value, bound = found
    if on is None:  # out of time before an incumbent: the bound still holds
        return {"bound": bound, "cuts": []}
    tangent = model.loss_bound(on) > model.last_loss + TANGENT_TOL
    if tangent:  # the candidate's loss column sits below the bound: a tangent there cuts it off
        model.add_tangent(on)
    cuts = []
    if search.feasible(on):
        search.offer(on)
    else:
        cuts.append(_check(net, k, model, on))
        search.repair(on)
    # HiGHS's earlier incumbents (pool, best last) that beat the answer and no cut forbids yet: each
    # is checked and cut, or kept; only the bound's own candidate gets the repair.
    for other in sorted({tuple(sorted(p)) for p in model.pool if set(p) != on}, key=lambda p: -search.weight(set(p))):
        other = set(other)
        if search.weight(other) <= search.value + 1e-9 or not model.satisfies_cuts(other):
            continue
        if search.feasible(other):
            search.offer(other)
        else:
            cuts.append(_check(net, k, model, other))
    return {"bound": bound, "cuts": [c for c in cuts if c]}


SOLVERS = ("highs", "scip")


def highs_loop(net: Network, models: list[IslandModel], searches: list[AnswerSearch], gap: float, deadline: float,
               max_rounds: int, warm: bool) -> dict:
    """Rounds of a fresh HiGHS solve per open island, each candidate checked and cut, until every island
    is proven or the budget ends. The islands' bounds (HiGHS dual bounds), open islands and counts."""
    bounds = {k: m.everything() for k, m in enumerate(models)}  # valid before any solve
    cuts, rounds, open_ = {"cover": 0, "no_good": 0}, 0, set(range(len(models)))
    while open_ and rounds < max_rounds and time.perf_counter() < deadline:
        rounds += 1
        for k in sorted(open_):
            out = _round(net, k, models[k], searches[k], deadline, warm)
            bounds[k] = searches[k].value if out is None else min(bounds[k], out["bound"])
            for kind in (out or {}).get("cuts", []):
                cuts[kind] += 1
            if bounds[k] - searches[k].value <= gap * max(bounds[k], 1e-9):
                open_.discard(k)
    return {"bounds": bounds, "open": open_, "cuts": cuts, "rounds": rounds,
            "solve_seconds": sum(m.solve_seconds for m in models)}


def solve_milp(grid: RestorationGrid, *, gap: float = 1e-4, time_limit: float = 900.0, max_rounds: int = 1000,
               solver: str = "highs", net: Network | None = None, models: list[IslandModel] | None = None,
               start=None) -> dict:
    """The best OpenDSS-feasible state found and the MILP's bound on every state's weighted load.

    ``solver``: ``highs`` (rounds of fresh solves, at most ``max_rounds``) or ``scip`` (one
    branch-and-cut tree per island with the OpenDSS check as a lazy constraint, ``scip.py``), on the
    same rows. ``net``/``models``: built once per feeder and reused across scenarios
    (``Network.refresh`` and ``set_scenario`` on each). ``start``: a breaker state (e.g. the greedy's),
    the answer search's first answer per island where it passes the check, and the solver's first
    incumbent (every round for HiGHS).
    """
    if solver not in SOLVERS:
        raise ValueError(f"optimum.milp.solver: '{solver}' is not one of {list(SOLVERS)}")
    begin = time.perf_counter()
    deadline = begin + time_limit
    if net is None:
        net = read_network(grid)
    else:
        net.refresh()
    data = net.scenario()
    if models is None:
        models = [IslandModel(net, k, data, HIGHS_GAP_SHARE * gap) for k in range(len(net.islands))]
    else:
        for m in models:
            m.set_scenario(data)
    build = time.perf_counter() - begin
    post = grid.evaluate(grid.post_outage_state)
    if not post.feasible:  # the cores alone fail: every state holds them (docs/optimum.md)
        return _result(grid, net, "infeasible", post, 0.0, 0, build, begin,
                       {"network": net, "models": models, "solver": solver})
    searches = [AnswerSearch(net, m, k) for k, m in enumerate(models)]
    if start is not None:
        for search in searches:
            search.seed(start)
    if solver == "scip":
        from .scip import scip_loop

        loop = scip_loop(net, models, searches, gap, deadline)
    else:
        loop = highs_loop(net, models, searches, gap, deadline, max_rounds, start is not None)
    state = tuple(max(island_state(net, s.k, s.best)[b] for s in searches) for b in range(len(grid.breaker_names)))
    best = grid.evaluate_fresh(state)
    consistent = all(m.satisfies_cuts(s.best) for m, s in zip(models, searches))
    # the rows themselves must admit the feasible answer (the per-phase balances: docs/optimum.md)
    admitted = all(m.admits(s.best) for m, s in zip(models, searches))
    bound = data.core_weighted + sum(loop["bounds"].values())
    status = "optimal" if not loop["open"] and consistent and admitted else "bounded"
    extra = {"cuts": loop["cuts"], "cuts_consistent": consistent, "rows_consistent": admitted, "islands": len(models),
             "milp_solve_seconds": loop["solve_seconds"], "solver": solver,
             **{k: loop[k] for k in ("nodes", "tangents", "injected", "repairs") if k in loop},
             "network": net, "models": models,  # for the next scenario of this grid (ScenarioOptima)
             "verify_seconds": time.perf_counter() - begin - build - loop["solve_seconds"]}
    return _result(grid, net, status, best, bound, loop["rounds"], build, begin, extra)


def _result(grid, net, status, best, bound, rounds, build, start, extra) -> dict:
    return {"method": "milp", "status": status, "best": best, "upper_bound_weighted": float(bound),
            "milp_rounds": rounds, "milp_build_seconds": build, "seconds": time.perf_counter() - start, **extra}
