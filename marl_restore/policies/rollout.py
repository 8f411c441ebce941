"""``rollout``: the base-policy rollout (Li et al., arXiv 2512.18885; Bertsekas's fortified rollout), a
centralized plan on top of a look-ahead greedy.

At each step a few candidate moves (:class:`~marl_restore.policies.greedy.Moves`: a dead section's breaker
with the open breakers on its path) are each scored by completing the scenario with the base policy from
the state they lead to (``greedy``: the per-kW look-ahead greedy; ``greedy_multi``: its best of three
rankings), and the best complete plan found so far (the incumbent, at first the base's own plan) is
followed one move. Candidates: the incumbent's next move first, then each ranking's best feasible move,
then the feasible moves in per-kW order, up to ``candidates``; another candidate replaces the incumbent
only if its completion restores strictly more. So the rollout never restores less than its base,
scenario by scenario, and ``candidates=1`` is exactly the base's plan. Power flows are the grid's
cached ones (one per electrically distinct state); completions are memoized per state.
"""

from __future__ import annotations

import time

from ..grid import RestorationGrid
from .greedy import RANKINGS, Move, Moves, after, plan_record

BASES = {"greedy": ("per_kw",), "greedy_multi": tuple(RANKINGS)}  # the base policy's rankings (best run kept)


class Completions:
    """The base policy's completion from a state: (restored weighted load, its moves), memoized."""

    def __init__(self, grid: RestorationGrid, moves: Moves, base: str):
        self.grid, self.moves, self.rankings = grid, moves, BASES[base]
        self.memo: dict[tuple[int, ...], tuple[float, list[Move]]] = {}

    def __call__(self, state: tuple[int, ...]) -> tuple[float, list[Move]]:
        if state not in self.memo:
            best = None
            for ranking in self.rankings:
                taken = self.moves.run(state, ranking)
                final = state
                for move in taken:
                    final = after(final, move)
                value = self.grid.evaluate(final).restored_weighted
                if best is None or value > best[0]:  # the first of equals, as greedy_multi keeps
                    best = (value, taken)
            self.memo[state] = best
        return self.memo[state]


def candidate_moves(moves: Moves, state: tuple[int, ...], own: Move, cap: int) -> list[Move]:
    """``own`` (the incumbent's next move), each ranking's best feasible move, then feasible moves in
    per-kW order: at most ``cap``, no repeats."""
    chosen = [own]
    if cap == 1:
        return chosen
    ranked = moves.ranked(state, *RANKINGS)
    for ranking in RANKINGS:
        best = next((m for m in ranked[ranking] if m in chosen or moves.feasible(state, m)), None)
        if best is not None and best not in chosen and len(chosen) < cap:
            chosen.append(best)
    for move in ranked["per_kw"]:
        if len(chosen) >= cap:
            break
        if move not in chosen and moves.feasible(state, move):
            chosen.append(move)
    return chosen


def rollout_plan(grid: RestorationGrid, candidates: int = 8, base: str = "greedy_multi") -> dict:
    """The rollout's plan on the grid's active scenario, from the post-outage state: a greedy plan's keys
    (``power_flows``: the solves it asked that the grid had not cached) with ``base`` and ``candidates``."""
    start = time.perf_counter()
    moves = Moves(grid)
    complete = Completions(grid, moves, base)
    state = grid.post_outage_state
    value, ahead = complete(state)  # the incumbent: the base's plan
    taken: list[Move] = []
    while ahead:
        for move in candidate_moves(moves, state, ahead[0], candidates)[1:]:
            score, rest = complete(after(state, move))
            if score > value:
                value, ahead = score, [move, *rest]
        taken.append(ahead.pop(0))
        state = after(state, taken[-1])
    return plan_record(grid, "rollout", taken, moves, start, base=base, candidates=candidates)
