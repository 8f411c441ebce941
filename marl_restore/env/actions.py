"""The action encoding of the restoration env: per group (agent), a Categorical over
[close b0, open b0, close b1, open b1, ...] of its own breakers (the paper's order); its observation is its breakers' status. Everything that reads or writes an action
index or slices an agent's observation goes through :class:`JointActions`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch


class JointActions:
    def __init__(self, group_breakers: dict[str, list[int]]):
        self.group_breakers = {k: list(b) for k, b in group_breakers.items()}
        self.group_names = list(self.group_breakers)
        self.n_actions = {k: 2 * len(b) for k, b in self.group_breakers.items()}
        # Index of each group's actions in the feeder-wide [close b0, open b0, ...] mask.
        self._mask_index = {k: np.array([2 * i + j for i in b for j in (0, 1)], dtype=np.int64)
                            for k, b in self.group_breakers.items()}
        self._breaker_index = {k: torch.tensor(b, dtype=torch.int64) for k, b in self.group_breakers.items()}

    def next_state(self, indices: Sequence[int], state: Sequence[int]) -> tuple[int, ...]:
        """The breaker state after the groups' actions (in ``group_names`` order)."""
        nxt = list(state)
        for k, a in zip(self.group_names, indices):
            if not 0 <= a < self.n_actions[k]:
                raise ValueError(f"action {a} of group '{k}' is outside 0..{self.n_actions[k] - 1}")
            nxt[self.group_breakers[k][a // 2]] = 1 - a % 2
        return tuple(nxt)

    def changes(self, group: str, action: int, state: Sequence[int]) -> bool:
        """Whether the group's action alone changes the state (not a redundant action)."""
        return int(state[self.group_breakers[group][action // 2]]) != 1 - action % 2

    def closes(self, group: str, state: Sequence[int] | torch.Tensor) -> torch.Tensor:
        """Bool mask over the group's actions: those that close one of its open breakers."""
        mask = torch.zeros(self.n_actions[group], dtype=torch.bool)
        mask[0::2] = torch.as_tensor(state)[self._breaker_index[group]] == 0
        return mask

    def stays(self, group: str, state: Sequence[int] | torch.Tensor) -> torch.Tensor:
        """Bool mask over the group's actions: the redundant ones (close a closed breaker, open an open one);
        ``state`` may be a batch of states [..., breakers]."""
        closed = torch.as_tensor(state)[..., self._breaker_index[group]] == 1
        return torch.stack([closed, ~closed], -1).flatten(-2)

    def stay(self, group: str, state: Sequence[int] | torch.Tensor) -> int:
        """A redundant action (changes nothing): valid whenever the current state is feasible."""
        return self.idle(group, int(state[self.group_breakers[group][0]]) == 1)

    def idle(self, group: str, first_closed: bool) -> int:
        """``stay`` from the group's own view: re-asserting its first breaker's status."""
        return 0 if first_closed else 1

    def label(self, group: str, action: int, breaker_names: Sequence[str], state: Sequence[int] | None = None) -> str:
        """What the action does; with the state it is taken in, ``stay`` for a redundant one."""
        breakers = self.group_breakers[group]
        if state is not None and not self.changes(group, action, state):
            return "stay"
        return f"{'close' if action % 2 == 0 else 'open'} {breaker_names[breakers[action // 2]]}"

    def masks(self, feeder: np.ndarray | None) -> dict[str, torch.Tensor]:
        """Per-group bool masks from the feeder-wide one (None: every action valid)."""
        if feeder is None:
            return {k: torch.ones(n, dtype=torch.bool) for k, n in self.n_actions.items()}
        return {k: torch.from_numpy(feeder[self._mask_index[k]]) for k in self.group_names}

    def observation(self, group: str, state: torch.Tensor) -> torch.Tensor:
        """The group's own breakers' status (float 0/1, spec order) from the full state."""
        return state[self._breaker_index[group]].to(torch.float32)
