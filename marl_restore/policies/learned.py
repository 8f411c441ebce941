"""The learned decentralized policy: each agent's Q-network on its own observation, greedy over the
actions it has not been refused (no mask: execution has no joint oracle)."""

from __future__ import annotations

import torch


class LearnedPolicy:
    def __init__(self, agents):
        self.qnets = {a.name: a.qnet for a in agents}

    def values(self, group: str, observation: torch.Tensor) -> torch.Tensor:
        """The group's Q-values of its observation (its bids under env.communication=island)."""
        return self.qnets[group](observation)

    def __call__(self, group: str, observation: torch.Tensor, banned: set[int]) -> int:
        q = self.values(group, observation)
        if banned:
            q = q.clone()
            q[list(banned)] = -torch.inf
        return int(q.argmax())
