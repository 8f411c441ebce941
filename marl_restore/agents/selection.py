"""Joint action selection during centralized training: epsilon-greedy plus the paper's repair.

Algorithm 1 of Vu et al.: each agent i draws its own eps_i, as independent learners do, which decides
whether its action is random (uniform over its valid actions) or greedy (its best masked Q-value). While
the joint action is invalid, a random agent drops its current choice (its top Q-value set to -inf, or
the drawn action removed) and re-selects. An agent left with no choice stays put (a redundant action,
valid whenever the current state is), so the loop ends. The stored action is the executed one.

With ``islands`` (``env.communication=island``), as execution does (:mod:`marl_restore.policies.island`),
each electrical island switches once per step: a greedy agent's choice is its best valid action, or its
best valid close when that action is to stay (as execution bids); of the island's agents whose choice switches
something, the one with the highest bid, its choice's Q-value (with ``env.bids=advantage`` less its value of staying; an exploring one, uniformly, when any
explores); the others stay. The repair then drops a random switching agent's choice and bids again.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

if TYPE_CHECKING:
    from ..env.actions import JointActions


def epsilon(episode: int, eps_max: float, eps_min: float, decay: float) -> float:
    """The paper's schedule: eps = eps_min + (eps_max - eps_min) * exp(-lambda * episode)."""
    return eps_min + (eps_max - eps_min) * math.exp(-decay * episode)


class JointEpsilonGreedy(TensorDictModuleBase):
    """Last module of the collection policy; reads every agent's masked Q-values."""

    def __init__(self, groups: list[str], stay_action: Callable[[str, torch.Tensor], int],
                 is_valid: Callable[[dict[str, int], torch.Tensor], bool] | None, *, seed: int = 0,
                 schedule: tuple[float, float, float] = (1.0, 1.0, 0.0),
                 islands: Callable[[torch.Tensor], list[list[str]]] | None = None,
                 actions: JointActions | None = None, advantage: bool = False):
        """``schedule``: (eps_max, eps_min, decay) of :func:`epsilon`; ``step(episode)`` advances it;
        ``islands`` (state -> the groups of each island) with the env's ``actions`` (which actions switch or
        close): one switching per island and step, the highest bid winning (with ``advantage``, bids are
        Q-values less the agent's Q-value of staying)."""
        super().__init__()
        self.islands, self.actions, self.advantage = islands, actions, advantage
        self.schedule = schedule
        self.groups = list(groups)
        self.in_keys = [(g, k) for g in self.groups for k in ("action_value", "action_mask")] + ["breaker_state"]
        self.out_keys = [(g, "action") for g in self.groups] + ["repair_rounds"]
        self.stay_action, self.is_valid = stay_action, is_valid
        self.generator = torch.Generator().manual_seed(seed)
        self.step(0)

    def step(self, episode: int) -> float:
        """Epsilon for ``episode`` (0 before the first): the paper's exponential schedule."""
        self.eps = epsilon(episode, *self.schedule)
        return self.eps

    def _uniform(self, candidates: torch.Tensor) -> int:
        idx = candidates.nonzero().flatten()
        return int(idx[torch.randint(len(idx), (1,), generator=self.generator)])

    def _bids(self, choices: dict[str, int], q: dict, explore: dict[str, bool], state) -> dict[str, int]:
        """The joint action: every choice, or with ``islands`` each island's winning one (others stay)."""
        if self.islands is None:
            return dict(choices)
        actions = {g: self.stay_action(g, state) for g in self.groups}
        for island in self.islands(state):
            bidders = [g for g in island if self.actions.changes(g, choices[g], state)]
            if not bidders:
                continue
            exploring = [g for g in bidders if explore[g]]
            if exploring:
                winner = exploring[int(torch.randint(len(exploring), (1,), generator=self.generator))]
            else:
                winner = max(bidders, key=lambda g: (self._bid(g, q[g], choices[g], state), -self.groups.index(g)))
            actions[winner] = choices[winner]
        return actions

    def _bid(self, group: str, q: torch.Tensor, action: int, state) -> float:
        """The action's value, with ``advantage`` over the agent's value of staying (the team's gain under VDN)."""
        return float(q[action] - q[self.actions.stays(group, state)].max()) if self.advantage else float(q[action])

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if td.batch_dims:
            raise ValueError("JointEpsilonGreedy acts on one environment (batch_size=())")
        state = td["breaker_state"]
        random_ok = exploration_type() in (ExplorationType.RANDOM, None)
        draws = torch.rand(len(self.groups), generator=self.generator)
        explore = {g: random_ok and float(draws[i]) < self.eps for i, g in enumerate(self.groups)}
        candidates = {g: td[g, "action_mask"].clone() for g in self.groups}
        q = {g: td[g, "action_value"] for g in self.groups}

        def pick(g: str) -> int:
            if not candidates[g].any():
                return self.stay_action(g, state)
            if explore[g]:
                return self._uniform(candidates[g])
            best = int(torch.where(candidates[g], q[g], -torch.inf).argmax())
            if self.islands is None or self.actions.changes(g, best, state):
                return best
            closes = candidates[g] & self.actions.closes(g, state)
            return int(torch.where(closes, q[g], -torch.inf).argmax()) if closes.any() else best  # as execution bids

        choices = {g: pick(g) for g in self.groups}
        actions = self._bids(choices, q, explore, state)
        rounds = 0
        while self.is_valid is not None and not self.is_valid(actions, state):
            rounds += 1
            movers = self.groups if self.islands is None else [g for g in self.groups if self.actions.changes(g, actions[g], state)]
            if not movers:  # everyone stays: the current state, feasible
                break
            g = movers[int(torch.randint(len(movers), (1,), generator=self.generator))]
            if candidates[g].any():
                candidates[g][choices[g]] = False
            choices[g] = pick(g)
            actions = self._bids(choices, q, explore, state)
        for g in self.groups:
            td.set((g, "action"), torch.tensor(actions[g], dtype=torch.int64))
        td.set("repair_rounds", torch.tensor([rounds], dtype=torch.int64))
        return td
