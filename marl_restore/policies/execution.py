"""Execution of a restoration, as an operator would run it, with a power-flow check before every action.

Decentralized (:func:`execute`): from the post-outage state of the grid's active scenario, each agent
picks an action from its own observation, never asking to close a breaker it sees out of service
(nor, with ``env.opening`` off, to open a closed one).
The joint action is solved in OpenDSS before it is carried out (fresh, or cached for learning
curves; one that only switches breakers between dead sections keeps the state's power flow, so its
check reuses the state's solve); an infeasible one is rejected and not executed, so no violating state is ever reached
(``violations`` counts executed violating states: 0 by construction). Each agent whose action was
rejected is told so, the only feedback it gets, and backs off at random, as stations sharing a
channel do: with probability 1/2 it waits one step (stays) before asking again, else it asks again
at once; an action rejected twice in the same state is banned until the state changes (the agent
then takes its next best). Waiting keeps each agent's own order, so the most valuable close is not
given up for a lesser one that happens to fit (the earlier rule, ban at the first rejection with
probability 1/2, gave up 22-76 % in three IEEE13 test scenarios that way). The coin is seeded, so an
execution is reproducible. A step where every agent that would move waits passes idle. The sequence
ends at the horizon (which also bounds the attempts) or when the joint action changes nothing and
nobody waits.

With ``fill`` (e.g. :class:`marl_restore.policies.GreedyLocal`), once every agent stays the agents
take turns, one per step in group order (a shared step clock; no messages): the agent whose turn it
is asks for ``fill``'s choice from its own observation, every other agent stays; a refused close,
which then did not fit on its own, is banned for that agent. It ends when a whole round of turns asks
for nothing, or after ``env.horizon`` x agents asks. Each agent can tell that everyone stayed from
its own observation: in a networked island every energized load changes every DER's output fraction.
With ``turns``, the policy itself runs that way from the post-outage state (no joint actions, so no
conflicts between agents), then ``fill`` if any. A ``fill`` with memory (:class:`marl_restore.policies.budget.LocalBudget`) is reset at the start and,
after each of its executed closes, shown the mover's own observation (``observe``); one that remembers
its refusals is told of each (``refused``); one on a shared clock
(:class:`marl_restore.policies.greedy.GreedyLocalClock`) takes turns once per stage of its schedule.

Centralized plans (:func:`execute_plan`): a list of breaker states, each checked the same way.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import torch

Choose = Callable[[str, torch.Tensor, set[int]], int]  # (group, observation, banned actions) -> action


class Screen:
    """A screen around a policy (``self.choose``): what execution tells the policy (its refusals) and
    reads from it (a shared clock) passes through to it."""

    choose: Choose

    def refused(self, group: str, action: int) -> None:
        getattr(self.choose, "refused", lambda g, a: None)(group, action)

    @property
    def clock(self):
        """The screened policy's shared clock, if it runs on one."""
        return getattr(self.choose, "clock", None)


def _checker(grid, fresh: bool) -> Callable:
    """(state, the executed state's result) -> the check of ``state``: a fresh solve, except where the
    state only switches breakers between dead sections (the executed state's solve holds, no new
    study needed), or the cached result (``fresh=False``)."""
    return grid.evaluate_fresh if fresh else (lambda state, since: grid.evaluate(state))


def _record(grid, state, current, sequence, rejected, seconds, decision_seconds) -> dict:
    return {
        "state": list(state),
        "closed_breakers": [b for b, s in zip(grid.breaker_names, state) if s],
        "restored_kw": current.restored_kw,
        "restored_weighted": current.restored_weighted,
        "restored_rated_kw": current.restored_rated_kw,
        "restored_pct_of_generation": 100.0 * current.restored_rated_kw / grid.available_kw if grid.available_kw else 0.0,
        "steps": len(sequence),
        "violations": 0,
        "rejected": rejected,
        "solution_seconds": seconds,
        "decision_seconds": decision_seconds,
        "sequence": sequence,
    }


@torch.inference_mode()
def execute(env, choose: Choose, fresh: bool = True, seed: int = 0, fill: Choose | None = None,
            turns: bool = False) -> dict:
    """A decentralized restoration on ``env``'s grid and active scenario (``env``: the groups, action
    encoding and observations). ``fresh=False`` reads cached power flows: for learning curves;
    ``seed``: the back-off coins'; ``fill``: the turn-taking completion once everyone stays;
    ``turns``: ``choose``'s agents take turns from the first step too (no joint actions, no back-off)."""
    grid = env.grid
    env.observer.refresh()  # the observations of the grid's active scenario
    check = _checker(grid, fresh)
    state = grid.post_outage_state
    current = check(state, None)
    coins = torch.Generator().manual_seed(seed)
    for policy in (choose, fill):  # a policy with memory (the local budget screen) starts afresh
        getattr(policy, "reset", lambda: None)()

    def never(g: str, state) -> set[int]:  # each agent sees its own breakers' service flags and status
        out = {2 * i for i, b in enumerate(env.group_breakers[g]) if b in grid.forbidden}
        if not env.opening:  # opening a closed breaker is not an action then
            out |= {2 * i + 1 for i, b in enumerate(env.group_breakers[g]) if state[b]}
        return out

    banned = {g: never(g, state) for g in env.group_names}
    strikes: dict[tuple[str, int], int] = {}  # (group, action): rejections in the current state
    waiting: set[str] = set()
    sequence, rejected, decide = [], 0, 0.0
    start = time.perf_counter()
    for step in range(1, 0 if turns else env.horizon + 1):
        full = torch.tensor(state)
        tick = time.perf_counter()
        actions = {g: env.actions.stay(g, state) if g in waiting else choose(g, env.observer(g, full, current), banned[g])
                   for g in env.group_names}
        decide += time.perf_counter() - tick
        waited, waiting = bool(waiting), set()
        before, nxt = state, env.joint_next_state(actions, state)
        moved = nxt != state
        if not moved and not waited:
            break
        result = check(nxt, current) if moved else current  # the power-flow check before the joint action is carried out
        if result.feasible:
            if moved:
                state, current = nxt, result
                banned, strikes = {g: never(g, state) for g in env.group_names}, {}
        else:
            rejected += 1
            for g, a in actions.items():
                if env.actions.changes(g, a, state):
                    strikes[g, a] = strikes.get((g, a), 0) + 1
                    if strikes[g, a] >= 2:
                        banned[g].add(a)
                    elif torch.rand((), generator=coins) < 0.5:
                        waiting.add(g)
        sequence.append(_step(env, step, actions, before, result, current))
    for stage in ([choose] if turns else []) + ([fill] if fill is not None else []):
        state, current, more, decide_stage = _stages(env, stage, state, current, check, never, sequence)
        rejected, decide = rejected + more, decide + decide_stage
    return _record(grid, state, current, sequence, rejected, time.perf_counter() - start, decide)


def _step(env, step: int, actions: dict, before, result, current) -> dict:
    """One entry of an execution's sequence: the joint action asked in state ``before`` (a redundant
    action reads ``stay``), whether it ran, the state after."""
    names = env.grid.breaker_names
    return {"step": step, "actions": {g: env.actions.label(g, a, names, before) for g, a in actions.items()},
            "executed": result.feasible, "violations": list(result.violations),
            "restored_kw": current.restored_kw, "restored_weighted": current.restored_weighted,
            "restored_rated_kw": current.restored_rated_kw}


def _stages(env, fill: Choose, state, current, check, never, sequence: list) -> tuple:
    """``_fill`` once, or once per stage of ``fill``'s shared clock (``fill.clock``: a schedule whose
    ``stage`` every agent counts, e.g. :class:`marl_restore.policies.greedy.GreedyLocalClock`)."""
    clock = getattr(fill, "clock", None)
    if clock is None:
        return _fill(env, fill, state, current, check, never, sequence)
    rejected, decide = 0, 0.0
    for k in range(len(clock.schedule)):
        clock.stage = k
        state, current, more, decide_stage = _fill(env, fill, state, current, check, never, sequence)
        rejected, decide = rejected + more, decide + decide_stage
    return state, current, rejected, decide


def _fill(env, fill: Choose, state, current, check, never, sequence: list) -> tuple:
    """The turn-taking completion (module docstring); appends its steps to ``sequence``."""
    groups, limit = env.group_names, env.horizon * len(env.group_names)
    banned = {g: never(g, state) for g in groups}
    rejected, decide, asks, quiet, turn = 0, 0.0, 0, 0, 0
    full = torch.tensor(state)
    while quiet < len(groups) and asks < limit:
        g = groups[turn % len(groups)]
        turn += 1
        tick = time.perf_counter()
        action = fill(g, env.observer(g, full, current), banned[g])
        decide += time.perf_counter() - tick
        actions = {h: action if h == g else env.actions.stay(h, state) for h in groups}
        before, nxt = state, env.joint_next_state(actions, state)
        if nxt == state:
            quiet += 1
            continue
        asks += 1
        result = check(nxt, current)
        if result.feasible:
            state, current, quiet, full = nxt, result, 0, torch.tensor(nxt)
            if hasattr(fill, "observe"):  # the mover measures its own DERs after its close
                fill.observe(g, env.observer(g, full, current))
            banned = {h: banned[h] | never(h, state) for h in groups}
        else:
            rejected += 1
            banned[g].add(action)
            getattr(fill, "refused", lambda g, a: None)(g, action)  # a policy that remembers its refusals
        sequence.append(_step(env, len(sequence) + 1, actions, before, result, current))
    return state, current, rejected, decide


def execute_plan(grid, states: list[tuple[int, ...]], fresh: bool = True, decision_seconds: float = 0.0) -> dict:
    """A centralized plan: each state checked before it is switched to; a rejected one is skipped."""
    check = _checker(grid, fresh)
    state = grid.post_outage_state
    current = check(state, None)
    sequence, rejected = [], 0
    start = time.perf_counter()
    for step, nxt in enumerate(map(tuple, states), start=1):
        result = check(nxt, current)
        switched = [b for b, (a, c) in enumerate(zip(state, nxt)) if a != c]
        if result.feasible:
            state, current = nxt, result
        else:
            rejected += 1
        sequence.append({"step": step, "actions": {"operator": ", ".join(
            f"{'close' if nxt[b] else 'open'} {grid.breaker_names[b]}" for b in switched)},
            "executed": result.feasible, "violations": list(result.violations), "state": list(nxt),
            "restored_kw": current.restored_kw, "restored_weighted": current.restored_weighted,
            "restored_rated_kw": current.restored_rated_kw})
    return _record(grid, state, current, sequence, rejected, time.perf_counter() - start + decision_seconds,
                   decision_seconds)
