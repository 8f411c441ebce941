"""Decentralized execution (the paper's testing phase), every step re-checked in OpenDSS.

From the post-outage state each agent acts greedily on its local observation (its own breakers'
status), with no mask. The joint action is applied and solved fresh in OpenDSS (no cache); a
violating joint action is counted and rolled back, as a protection relay would refuse it. The
sequence stops at the horizon or when the joint action changes nothing (the policy is then at a
fixed point) or after a rolled-back joint action (it would be repeated forever).
"""

from __future__ import annotations

import time

import torch
from tensordict import TensorDict

from ..agents import DQNAgent


@torch.inference_mode()
def decentralized_rollout(env, agents: list[DQNAgent], fresh: bool = True) -> dict:
    """``fresh=False`` reads cached power flows: for learning curves, not for reported results."""
    grid = env.grid
    check = grid.evaluate_fresh if fresh else grid.evaluate
    state = grid.post_outage_state
    current = check(state)
    sequence, violations = [], 0
    start = time.perf_counter()
    for step in range(1, env.horizon + 1):
        full = torch.tensor(state)
        actions = {}
        for agent in agents:
            local = TensorDict({agent.obs_key: env.actions.observation(agent.name, full)}, batch_size=())
            actions[agent.name] = int(agent.greedy(local)[agent.action_key])
        nxt = env.joint_next_state(actions, state)
        if nxt == state:
            break
        result = check(nxt)  # the OpenDSS check of this step
        if result.feasible:
            state, current = nxt, result
        else:  # rolled back; a deterministic policy would repeat it on every later step
            violations += 1
        sequence.append({
            "step": step,
            "actions": {g: env.actions.label(g, a, grid.breaker_names) for g, a in actions.items()},
            "feasible": result.feasible,
            "violations": list(result.violations),
            "restored_kw": current.restored_kw,
            "restored_weighted": current.restored_weighted,
            "restored_rated_kw": current.restored_rated_kw,
        })
        if not result.feasible:
            break
    seconds = time.perf_counter() - start
    return {
        "state": list(state),
        "closed_breakers": [b for b, s in zip(grid.breaker_names, state) if s],
        "restored_kw": current.restored_kw,
        "restored_weighted": current.restored_weighted,
        "restored_rated_kw": current.restored_rated_kw,
        "restored_pct_of_generation": 100.0 * current.restored_rated_kw / grid.available_kw,
        "violations_eval": violations,
        "solution_seconds": seconds,
        "sequence": sequence,
    }
