"""Greedy baselines beside the learned policy, on the same grid and the same checks.

``greedy_plan``: the centralized look-ahead greedy. A move closes a dead section's breaker together
with every open breaker on its path to an energized island (so load behind nested breakers is seen);
moves are ranked by weighted gain per kW of rated load added (ties: the larger gain, then fewer
breakers), and the best one that keeps the grid feasible (cached power flow, budget screen first) is
taken, until none is. Executed as a switching sequence: a move's breakers close farthest first, so
every close but the last switches a dead section and the grid only ever passes through the states
the greedy checked.

``greedy_multi_plan``: the same greedy run under each of ``RANKINGS`` (per kW; largest gain; priority
first: the highest section weight on the move's path, then per kW), the run that restores most kept.
Per kW alone fills a DER's worst phase with ordinary load before a heavy priority lateral whose path
starts with ordinary sections (IEEE123, ``scenario=random``: 8 of 100 test scenarios 19-29 % below the
optimum, docs/scenarios.md); the other two orders take that lateral first, and a knapsack greedy
that keeps the better of per-kW and largest-gain is the textbook guard against the per-kW trap.
"""

from __future__ import annotations

import time

import networkx as nx
import numpy as np

import torch

from ..grid import RestorationGrid


def _section_graph(grid: RestorationGrid) -> nx.Graph:
    graph = nx.Graph()
    graph.add_nodes_from(range(grid.n_sections))
    for b, (u, v) in enumerate(grid.breaker_sections):
        graph.add_edge(u, v, breaker=b)
    return graph


# sort keys of a move (gain per kW, gain, breakers, the highest section weight on its path)
RANKINGS = {
    "per_kw": lambda m: (-m[0], -m[1], len(m[2])),
    "gain": lambda m: (-m[1], -m[0], len(m[2])),
    "priority": lambda m: (-m[3], -m[0], -m[1], len(m[2])),
}

Move = tuple[int, ...]  # the breakers a move closes, from the energized island outwards


class Moves:
    """The look-ahead moves of the grid's active scenario (``forbidden``: breakers that may not close,
    default the scenario's out-of-service ones), ranked and checked; ``checks`` counts the feasibility
    checks asked, ``power_flows()`` the solves since it was built (those the grid had not cached)."""

    def __init__(self, grid: RestorationGrid, forbidden: frozenset[int] | None = None):
        self.grid, self.graph = grid, _section_graph(grid)
        self.forbidden = grid.forbidden if forbidden is None else forbidden
        self.value = np.bincount(grid.load_section, weights=grid.load_rated_kw * grid.load_weight,
                                 minlength=grid.n_sections)
        self.kw = np.bincount(grid.load_section, weights=grid.load_rated_kw, minlength=grid.n_sections)
        self.checks, self._solves = 0, grid.solve_cache_info().misses

    def power_flows(self) -> int:
        return self.grid.solve_cache_info().misses - self._solves

    def ranked(self, state: tuple[int, ...], *rankings: str) -> dict[str, list[Move]]:
        """Every move from ``state`` in each of ``rankings``' orders (keys of ``RANKINGS``)."""
        found = _moves(self.grid, self.graph, state, self.value, self.kw, self.forbidden)
        return {r: [tuple(path) for _, _, path, _ in sorted(found, key=RANKINGS[r])] for r in rankings}

    def feasible(self, state: tuple[int, ...], move: Move) -> bool:
        self.checks += 1
        return self.grid.is_feasible(after(state, move))

    def first_feasible(self, state: tuple[int, ...], ranking: str) -> Move | None:
        """The move ``ranking`` takes from ``state``: its best one that keeps the grid feasible."""
        return next((m for m in self.ranked(state, ranking)[ranking] if self.feasible(state, m)), None)

    def run(self, state: tuple[int, ...], ranking: str) -> list[Move]:
        """The greedy's moves from ``state`` under ``ranking``, until none is feasible."""
        taken = []
        while (move := self.first_feasible(state, ranking)) is not None:
            taken.append(move)
            state = after(state, move)
        return taken


def after(state: tuple[int, ...], move: Move) -> tuple[int, ...]:
    """``state`` with ``move``'s breakers closed."""
    nxt = list(state)
    for b in move:
        nxt[b] = 1
    return tuple(nxt)


def switching_sequence(state: tuple[int, ...], moves: list[Move]) -> list[list[int]]:
    """The breaker states of ``moves`` from ``state``, one close each: a move's breakers close farthest
    first, so only its last close energizes anything."""
    sequence = []
    for move in moves:
        for b in reversed(move):
            state = after(state, (b,))
            sequence.append(list(state))
    return sequence


def _moves(grid: RestorationGrid, graph: nx.Graph, state: tuple[int, ...], value: np.ndarray,
           kw: np.ndarray, forbidden: frozenset[int]) -> list[tuple[float, float, list[int], float]]:
    """(gain per kW, gain, breakers from the energized island outwards, the highest weight per kW of a
    section on the path) for every dead section that open, allowed breakers can connect to an
    energized island."""
    energized = grid.energized_sections(state)
    parent = {}  # BFS over open breakers from the energized sections: section -> (previous, breaker)
    frontier = list(energized)
    while frontier:
        nxt = []
        for s in frontier:
            for t in graph[s]:
                b = graph.edges[s, t]["breaker"]
                if t in energized or t in parent or state[b] or b in forbidden:
                    continue
                parent[t] = (s, b)
                nxt.append(t)
        frontier = nxt
    moves = []
    for t in parent:
        path, sections, s = [], [], t
        while s not in energized:
            sections.append(s)
            s, b = parent[s]
            path.append(b)
        gain, added = float(value[sections].sum()), float(kw[sections].sum())
        if gain > 0:
            weights = [value[s] / kw[s] if kw[s] > 0 else 0.0 for s in sections]
            moves.append((gain / added if added > 0 else np.inf, gain, path[::-1], max(weights)))
    return moves


def plan_record(grid: RestorationGrid, policy: str, taken: list[Move], moves: Moves, start: float, **extra) -> dict:
    """A centralized plan: ``taken`` from the post-outage state as a switching sequence, with what its
    final state restores (cached power flow), the checks and power flows of ``moves`` and the seconds
    since ``start``."""
    state = grid.post_outage_state
    for move in taken:
        state = after(state, move)
    result = grid.evaluate(state)
    return {"policy": policy, "state": list(state), "sequence": switching_sequence(grid.post_outage_state, taken),
            "restored_weighted": result.restored_weighted, "restored_rated_kw": result.restored_rated_kw,
            "restored_kw": result.restored_kw, "checks": moves.checks, "power_flows": moves.power_flows(), **extra,
            "seconds": time.perf_counter() - start}


def greedy_plan(grid: RestorationGrid, forbidden: frozenset[int] | None = None, ranking: str = "per_kw") -> dict:
    """The look-ahead greedy from the post-outage state, on the grid's active scenario. ``forbidden``:
    breakers that may not close (default: the scenario's out-of-service ones); ``ranking``: a key of
    ``RANKINGS``."""
    start = time.perf_counter()
    moves = Moves(grid, forbidden)
    taken = moves.run(grid.post_outage_state, ranking)
    return plan_record(grid, "greedy", taken, moves, start)


def greedy_multi_plan(grid: RestorationGrid) -> dict:
    """The look-ahead greedy under every ranking of ``RANKINGS``; the plan that restores the most weighted
    load (ties: the first in ``RANKINGS``), with the seconds and checks of all runs."""
    plans = [greedy_plan(grid, ranking=r) for r in RANKINGS]
    best = max(plans, key=lambda p: p["restored_weighted"])  # max keeps the first of equals
    return {**best, "policy": "greedy_multi", "ranking": list(RANKINGS)[plans.index(best)],
            **{k: sum(p[k] for p in plans) for k in ("checks", "power_flows", "seconds")}}


GREEDY_PLANS = {"greedy": greedy_plan, "greedy_multi": greedy_multi_plan}  # centralized plans by policy name


class GreedyLocal:
    """The decentralized greedy, the fair baseline for decentralized agents: each agent ranks only its
    own open, in-service breakers by the same rule (weighted gain per kW, looking ahead along its own
    nested breakers), from only what its ``local`` observation holds (statuses, out-of-service flags,
    each section's demand and weight) and its microgrid's fixed layout (which of its breakers hangs
    behind which), and asks to close the first open breaker of the best path. It ignores the shared
    budget and relies on the execution check: a refused close is banned and the next best is asked."""

    def __init__(self, env):
        if env.observer.kind != "local":
            raise ValueError("greedy_local reads the local observation: build the env with env.observation=local")
        self.env = env
        self.parent = {g: {i: p for i, p in enumerate(env.observer.parents(g)) if p >= 0} for g in env.group_names}

    def __call__(self, group: str, observation: torch.Tensor, banned: set[int]) -> int:
        n = len(self.env.group_breakers[group])
        status, out, demand, weight = (observation[k * n:(k + 1) * n].tolist() for k in range(4))
        best = None
        for i in range(n):
            path = [i]
            while path[-1] in self.parent[group] and not status[self.parent[group][path[-1]]]:
                path.append(self.parent[group][path[-1]])
            first = path[-1]
            if status[i] or any(out[j] for j in path) or 2 * first in banned:
                continue
            kw = sum(demand[j] for j in path)
            gain = sum(demand[j] * weight[j] for j in path)
            if gain <= 0 or not self._accepts(group, kw, gain):
                continue
            key = (gain / kw if kw > 0 else float("inf"), gain, -len(path))
            if best is None or key > best[0]:
                best = (key, first)
        return 2 * best[1] if best else self.env.actions.idle(group, bool(status[0]))

    def _accepts(self, group: str, kw: float, gain: float) -> bool:
        """Whether a move of ``kw`` and weighted ``gain`` (observed units) may be asked for: any."""
        return True


# The shared clock of ``GreedyLocalClock``: weight-per-kW levels (as the spec weighs load: critical 10,
# drawn priorities 2-5, ordinary 1), and within each level weighted-gain thresholds from the case's largest
# possible gain (every DER's rated kW at the largest weight) down by CLOCK_RATIO while at least
# CLOCK_FLOOR_KW, then 0. (A fixed top of 2000 kW let IEEE13's 400-kW critical section go before its
# 1300-kW one, which then no longer fit: 2.59 % mean gap against 0.30 %.)
CLOCK_LEVELS = (10.0, 5.0, 3.0, 2.0, 1.5, 1.2, 1.01, 0.99)
CLOCK_RATIO, CLOCK_FLOOR_KW = 0.7, 1.0
CLOCK_BACKOFF = 4  # a close refused for the n-th time is asked again CLOCK_BACKOFF ** n stages later


class GreedyLocalClock(GreedyLocal):
    """``greedy_local`` on a shared clock: the decentralized rule, ordered almost as the centralized
    per-kW greedy orders its moves. The agents take turns through a fixed schedule of stages that every
    agent knows (a step clock, no messages); at each stage the agent whose turn it is asks for its best
    own move (the ``greedy_local`` rule) whose weighted gain per kW is at least the stage's level and,
    below the level before it, whose weighted gain in kW is at least the stage's threshold. A stage ends
    when a whole round asks for nothing. A refused close is asked again only ``backoff ** n`` stages
    after its n-th refusal: a close refused on a phase limit can fit later, once load on the other
    phases has moved the reference unit's currents. Everything it reads is in the agent's ``local``
    observation, its microgrid's fixed layout and DER rating, the case's DER rating and largest weight (the
    top of the gain thresholds), and its own refusals."""

    def __init__(self, env, backoff: int = CLOCK_BACKOFF):
        super().__init__(env)
        self.scale = env.observer.weight_scale  # observed weights are over it
        gains, g = [], self.scale * float(env.grid.base_der_kw.sum())
        while g >= CLOCK_FLOOR_KW:
            gains.append(g)
            g *= CLOCK_RATIO
        gains.append(0.0)
        self.schedule, upper = [], float("inf")
        for level in CLOCK_LEVELS:
            self.schedule += [(level, upper, gain) for gain in gains]
            upper = level
        self.backoff = backoff
        self.rating = {g: float(env.grid.base_der_kw[d].sum()) for g, d in env.observer.group_ders.items()}
        self.reset()

    @property
    def clock(self) -> "GreedyLocalClock":
        return self

    def reset(self) -> None:
        """A new restoration: the first stage, no refusals."""
        self.stage = 0
        self.refusals: dict[tuple[str, int], tuple[int, int]] = {}  # (group, action) -> (refusals, stage asked again)

    def refused(self, group: str, action: int) -> None:
        count = self.refusals.get((group, action), (0, 0))[0] + 1
        self.refusals[group, action] = (count, self.stage + self.backoff ** count)

    def __call__(self, group: str, observation: torch.Tensor, banned: set[int]) -> int:
        mine = {(a, again) for (g, a), (_, again) in self.refusals.items() if g == group}
        banned = (banned - {a for a, _ in mine}) | {a for a, again in mine if again > self.stage}
        return super().__call__(group, observation, banned)

    def _accepts(self, group: str, kw: float, gain: float) -> bool:
        """The stage's thresholds: weight per kW at least its level, and below the level before it a
        weighted gain of at least its threshold (in kW, through the agent's DER rating)."""
        level, upper, least = self.schedule[self.stage]
        per_kw = gain / kw * self.scale if kw > 0 else float("inf")
        return per_kw >= level and (per_kw >= upper or gain * self.scale * self.rating[group] >= least)
