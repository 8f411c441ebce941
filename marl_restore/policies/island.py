"""Execution under ``env.communication=island``: each electrical island agrees, step by step, which of its
agents switches (docs/communication.md).

At each step, per energized island (the microgrids joined through closed breakers; a microgrid in no
energized island is an island of its own): every agent of the island computes its best action from
its own observation (which holds the island's messages, :mod:`marl_restore.env.observations`) among
those it has not been refused and the island's budget admits (the closes whose demand behind them
fits the headroom message: the exact budget screen, the mask training ran with), and bids
the value of its best action when that switches something, else of its best close (staying never
outbids a close: restorable load is not left dark while a member can still close one), with
``env.bids=advantage`` less its value of staying (under VDN's sum, the best joint action with one
member switching); the highest
bid switches, after a power-flow check of that island's switching (islands are electrically
apart, so each is checked on its own). A refused action is banned for its agent until the state
changes. Messages per step: the island's :data:`~marl_restore.env.observations.MESSAGES` aggregates to
each member, and one bid (a number) from each member to the others. The sequence ends when no island
bids, or after ``env.horizon`` x agents asks.

The training selection (:class:`marl_restore.agents.selection.JointEpsilonGreedy` with ``islands``)
applies the same rule, so the policy is trained on the execution it is evaluated on.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import torch

from .execution import _checker, _record, _step

Values = Callable[[str, torch.Tensor], torch.Tensor]  # (group, observation) -> its Q-values


def best_bid(env, values: Values, group: str, observation: torch.Tensor, banned: set[int], state) -> tuple[float, int] | None:
    """The group's bid: (value, with ``env.bids=advantage`` over staying; action) of its best action not ``banned`` when that action switches
    something, else of its best close (staying never outbids restoring load; opening never replaces
    staying); None when it has neither."""
    q = values(group, observation).clone()
    stay = float(q[env.actions.stays(group, state)].max()) if env.config.bids == "advantage" else 0.0
    if banned:
        q[list(banned)] = -torch.inf
    action = int(q.argmax())
    if not env.actions.changes(group, action, state):
        q[~env.actions.closes(group, state)] = -torch.inf
        action = int(q.argmax())
    return (float(q[action]) - stay, action) if torch.isfinite(q[action]) else None


@torch.inference_mode()
def execute_island(env, values: Values, fresh: bool = True, seed: int = 0) -> dict:
    """A restoration on ``env``'s active scenario where each island's best bid switches (module docstring).
    ``seed`` is unused (no coins: bids are deterministic); kept for the executor's signature."""
    grid = env.grid
    env.observer.refresh()
    check = _checker(grid, fresh)
    state = grid.post_outage_state
    current = check(state, None)

    def never(state) -> dict[str, set[int]]:  # per agent: own service flags, the opening rule, the island budget
        fits, out = grid.flips_within_budget(state), {}
        if env.observer.forecasts:
            fits &= env.observer.phase_fits(state, current)
        for g, breakers in env.group_breakers.items():
            out[g] = {2 * i + int(state[b]) for i, b in enumerate(breakers) if not fits[b]}
            out[g] |= {2 * i for i, b in enumerate(breakers) if b in grid.forbidden}
            if not env.opening:
                out[g] |= {2 * i + 1 for i, b in enumerate(breakers) if state[b]}
        return out

    banned = never(state)
    sequence, rejected, decide, asks = [], 0, 0.0, 0
    limit = env.horizon * len(env.group_names)
    start = time.perf_counter()
    while asks < limit:
        bid_any = False
        for island in env.observer.islands(state):
            full = torch.tensor(state)
            tick = time.perf_counter()
            bids = {g: best_bid(env, values, g, env.observer(g, full, current), banned[g], state) for g in island}
            bids = {g: b for g, b in bids.items() if b is not None}
            decide += time.perf_counter() - tick
            if not bids:
                continue
            bid_any, asks = True, asks + 1
            winner = max(bids, key=lambda g: (bids[g][0], -env.group_names.index(g)))
            actions = {g: bids[g][1] if g == winner else env.actions.stay(g, state) for g in env.group_names}
            before, nxt = state, env.joint_next_state(actions, state)
            result = check(nxt, current)
            if result.feasible:
                state, current = nxt, result
                banned = never(state)
            else:
                rejected += 1
                banned[winner].add(bids[winner][1])
            sequence.append(_step(env, len(sequence) + 1, actions, before, result, current))
            if asks >= limit:
                break
        if not bid_any:
            break
    return _record(grid, state, current, sequence, rejected, time.perf_counter() - start, decide)
