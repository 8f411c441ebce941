"""Teacher demonstrations for DQN from demonstrations (Hester et al., AAAI 2018).

A centralized teacher (the look-ahead greedy, its best of three rankings, or the per-scenario MILP's answer) is played as decentralized
joint actions on its own scenarios: at each step every agent closes its next breaker in the teacher's
switching order, all at once when that joint action is feasible, else only the owner of the teacher's
next breaker (a state the teacher itself checked); an agent with nothing left to close stays. Under
``env.communication=island`` each island switches once per step, as its bids do: the owner of the
teacher's next breaker in that island. The
episodes are stepped in the env, so their rewards, observations and masks are the env's own. Each
agent keeps its part in a demonstration buffer of its own; its updates add a TD loss and a
large-margin loss on a sample of it (:meth:`marl_restore.agents.dqn.DQNAgent.update`).

Training only ever sees what the agents observe locally: the teacher's plan is centralized, but what
is stored per agent is its own observation and its own action, so execution stays decentralized.
"""

from __future__ import annotations

import logging
import time

import torch
from tensordict import TensorDictBase

from ..config import Config
from ..env import RestorationEnv, sampler
from ..policies.greedy import GREEDY_PLANS

log = logging.getLogger(__name__)


def teacher_order(cfg: Config, grid) -> list[int]:
    """The breakers the teacher closes on the grid's active scenario, in its switching order."""
    if cfg.train.teacher in GREEDY_PLANS:
        states = [tuple(s) for s in GREEDY_PLANS[cfg.train.teacher](grid)["sequence"]]
    else:
        from ..optimum.plan import milp_plan

        states = [tuple(s["state"]) for s in milp_plan(cfg, grid)["sequence"] if s["executed"]]
    order, previous = [], grid.post_outage_state
    for state in states:
        order += [b for b, (a, c) in enumerate(zip(previous, state)) if c and not a]
        previous = state
    return order


def teacher_actions(env: RestorationEnv, pending: list[int]) -> dict[str, int]:
    """One joint action towards the teacher's state: every agent's next breaker when that is feasible
    together, else only the owner of the teacher's next one; if not even that (on IEEE123: 14 of 3000 steps
    in 200 episodes, where earlier parallel closes left a state the teacher never checked),
    everyone stays and that breaker is dropped. ``pending``: the teacher's order, updated in place."""
    state = env.breaker_state
    pending[:] = [b for b in pending if not state[b]]
    stay = {g: env.actions.stay(g, state) for g in env.group_names}
    joint = dict(stay)
    owner = {b: g for g, breakers in env.group_breakers.items() for b in breakers}
    if env.config.communication == "island":  # one switching per island: its first pending breaker's owner
        for island in env.observer.islands(state):
            mine = next((b for b in pending if owner[b] in island), None)
            if mine is not None:
                joint[owner[mine]] = 2 * env.group_breakers[owner[mine]].index(mine)
    else:
        for g, breakers in env.group_breakers.items():
            mine = next((b for b in pending if b in breakers), None)
            if mine is not None:
                joint[g] = 2 * breakers.index(mine)
    if not pending or env.grid.is_feasible(env.joint_next_state(joint)):
        return joint
    first = owner[pending[0]]
    alone = {**stay, first: 2 * env.group_breakers[first].index(pending[0])}
    if env.grid.is_feasible(env.joint_next_state(alone)):
        return alone
    pending.pop(0)
    return stay


def alternatives(env: RestorationEnv, group: str, action: int, joint: dict[str, int]) -> torch.Tensor:
    """The actions the margin loss ranks below the teacher's: every one that does not lead where it
    does, masked-out ones included (execution has no mask: a close that does not fit must score below
    staying); when the teacher stays, every other redundant action is as good, so none of them counts.
    Under ``env.communication=island`` an agent that stays while another of its island switches was
    outbid, not told its closes are bad: no margin then."""
    out = torch.ones(env.n_actions[group], dtype=torch.bool)
    state = env.breaker_state
    if (env.config.communication == "island" and not env.actions.changes(group, action, state)
            and any(env.actions.changes(g, a, state) for g, a in joint.items())):
        out[:] = False
        out[action] = True
        return out
    if not env.actions.changes(group, action, env.breaker_state):
        for a in range(len(out)):
            if a != action and not env.actions.changes(group, a, env.breaker_state):
                out[a] = False
    out[action] = True
    return out


def askable(env: RestorationEnv, group: str) -> torch.Tensor:
    """The actions the agent could ask for now in execution: those that switch a breaker, never closing one out
    of service (nor, with ``env.opening`` off, opening one). The team learner's island margin ranks them."""
    state, grid = env.breaker_state, env.grid
    out = torch.zeros(env.n_actions[group], dtype=torch.bool)
    for i, b in enumerate(env.group_breakers[group]):
        out[2 * i] = not state[b] and b not in grid.forbidden
        out[2 * i + 1] = bool(state[b]) and env.opening
    return out


def demonstration(env: RestorationEnv, cfg: Config) -> TensorDictBase:
    """One teacher episode of ``env.horizon`` steps (TorchRL's ``rollout``, as a collector would return
    it), plus ``(group, "demo_alternatives")``, ``(group, "demo_askable")`` and ``(group, "demo_island")``
    (the index of the agent's island in the step's state)."""
    td = env.reset()
    pending = teacher_order(cfg, env.grid)

    def teacher(td: TensorDictBase) -> TensorDictBase:
        joint = teacher_actions(env, pending)
        island = {g: k for k, members in enumerate(env.observer.islands(env.breaker_state)) for g in members}
        for g, a in joint.items():
            td[g, "action"] = torch.tensor(a)
            td[g, "action_mask"][a] = True  # the teacher's move passed the power flow, whatever a screen says
            td[g, "demo_alternatives"] = alternatives(env, g, a, joint)
            td[g, "demo_askable"] = askable(env, g)
            td[g, "demo_island"] = torch.tensor(island[g])
        return td

    return env.rollout(env.horizon, teacher, auto_reset=False, tensordict=td)


def demonstrations(env: RestorationEnv, cfg: Config) -> TensorDictBase | None:
    """``train.demonstrations`` teacher episodes [episodes, horizon] on the teacher split's scenarios
    (the case itself with ``scenario=fixed``), on ``env``'s grid; None when there are none."""
    count = cfg.train.demonstrations
    if not count:
        return None
    start = time.perf_counter()
    teacher_env = RestorationEnv(env.grid, cfg.env, scenario=sampler(cfg, "teacher", cfg.seed), seed=cfg.seed)
    episodes = torch.stack([demonstration(teacher_env, cfg) for _ in range(count)])
    log.info("%d %s demonstrations in %.1f s, mean reward per episode %.3f", count, cfg.train.teacher,
             time.perf_counter() - start, float(episodes["next", "reward"].sum(1).mean()))
    return episodes
