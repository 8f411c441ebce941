"""Independent DQN agents: per agent a Q-network, a target network, a replay buffer, a DQNLoss.

A thin layer over TorchRL: a Q-network (:mod:`.networks`) + ``QValueActor`` (masked greedy head), ``DQNLoss`` (target
network, optional double DQN), ``HardUpdate``/``SoftUpdate``, ``TensorDictReplayBuffer``.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate

from ..env.observations import MESSAGES
from ..config import AgentConfig
from .networks import make_qnet


def large_margin(q: torch.Tensor, action: torch.Tensor, alternatives: torch.Tensor, margin: float) -> torch.Tensor:
    """DQfD's large-margin loss per sample: max over the alternatives of Q(s, a) + margin [a != a_E], less
    Q(s, a_E). ``q`` [..., actions], ``action`` [..., 1] (the teacher's), ``alternatives`` bool like ``q``."""
    bonus = torch.full_like(q, margin).scatter_(-1, action, 0.0)
    best = torch.where(alternatives, q + bonus, -torch.inf).amax(-1)
    return best - q.gather(-1, action).squeeze(-1)


class DQNAgent:
    """One agent: acts on its own observation, learns from its own replay buffer."""

    def __init__(self, name: str, n_obs: int, n_actions: int, action_spec, cfg: AgentConfig, layout: dict | None = None):
        self.name, self.cfg = name, cfg
        self.obs_key, self.mask_key = (name, "observation"), (name, "action_mask")
        self.action_key, self.value_key = (name, "action"), (name, "action_value")
        self.qnet = make_qnet(cfg.network, n_obs, n_actions, cfg.hidden, layout)
        self.actor = QValueActor(
            self.qnet, in_keys=[self.obs_key], spec=action_spec, action_space="categorical",
            action_key=self.action_key, action_value_key=self.value_key,
            chosen_action_value_key=(name, "chosen_action_value"),
            action_mask_key=self.mask_key)  # an unmasked env emits all-True masks: same code path
        self.loss = DQNLoss(self.actor, delay_value=True, double_dqn=cfg.double_dqn,
                            loss_function=cfg.loss_function, action_space="categorical")
        self.loss.set_keys(action=self.action_key, action_value=self.value_key,
                           value=(name, "chosen_action_value"), reward="reward", done="done",
                           terminated="terminated")
        self.loss.make_value_estimator(gamma=cfg.gamma)
        self.target_updater = (HardUpdate(self.loss, value_network_update_interval=cfg.k_max)
                               if cfg.target_update == "hard" else SoftUpdate(self.loss, tau=cfg.tau))
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=cfg.lr)
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size), batch_size=cfg.batch_size)
        self.keys = [name, ("next", name), ("next", "reward"), ("next", "done"), ("next", "terminated")]
        self.demos, self.demo_margin, self.demo_weight = None, 0.0, 0.0

    def own_steps(self, batch: TensorDictBase) -> TensorDictBase:
        """The agent's transitions of ``batch`` [..., T] (episodes as collected), flat."""
        return batch.select(*self.keys).reshape(-1)

    def demonstrate(self, episodes: TensorDictBase, margin: float, weight: float) -> None:
        """Keep the agent's part of teacher episodes (``(name, "demo_alternatives")`` included) in a
        demonstration buffer of its own, never overwritten; :meth:`update` then also learns from it."""
        steps = self.own_steps(episodes)
        self.demos = TensorDictReplayBuffer(storage=LazyTensorStorage(len(steps)), batch_size=self.cfg.batch_size)
        self.demos.extend(steps)
        self.demo_margin, self.demo_weight = margin, weight

    def margin_loss(self, sample: TensorDictBase) -> torch.Tensor:
        q = self.qnet(sample[self.obs_key])
        return large_margin(q, sample[self.action_key].unsqueeze(-1), sample[self.name, "demo_alternatives"],
                            self.demo_margin).mean()

    def extend(self, batch: TensorDictBase, refusal_penalty: float | None = None) -> None:
        """The agent's transitions of a collected batch into its replay buffer; with ``refusal_penalty``
        also :meth:`refusals` of it."""
        steps = self.own_steps(batch)
        self.buffer.extend(steps)
        refused = self.refusals(steps, refusal_penalty) if refusal_penalty is not None else None
        if refused is not None:
            self.buffer.extend(refused)

    def refusals(self, steps: TensorDictBase, penalty: float) -> TensorDictBase | None:
        """What execution, which has no mask, needs the Q-network to know: per step whose mask ruled
        an action out, that action (drawn uniformly, torch's global RNG) rolled back with ``penalty``,
        the state unchanged. Its stored mask admits the action, so its chosen value is finite."""
        mask = steps[self.mask_key]
        rows = (~mask).any(-1).nonzero().flatten()
        if not rows.numel():
            return None
        return self._rolled_back(steps, rows, torch.multinomial((~mask[rows]).float(), 1).squeeze(-1), penalty)

    def _rolled_back(self, steps: TensorDictBase, rows: torch.Tensor, actions: torch.Tensor,
                     penalty: float) -> TensorDictBase:
        """Steps ``rows`` with ``actions`` refused: admitted by the stored mask (so the chosen value is
        finite), ``penalty`` as reward, the next observation the unchanged one."""
        refused = steps[rows].clone()
        refused[self.action_key] = actions
        refused[self.mask_key][torch.arange(len(rows)), actions] = True
        refused["next", self.name] = steps[rows][self.name].select("observation", "action_mask").clone()
        refused["next", "reward"] = torch.full_like(refused["next", "reward"], penalty)
        return refused

    def update(self) -> float:
        sample = self.buffer.sample()
        loss = self.loss(sample)["loss"]
        if self.demos is not None:
            demo = self.demos.sample()
            loss = loss + self.loss(demo)["loss"] + self.demo_weight * self.margin_loss(demo)
        self.optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.loss.parameters(), self.cfg.grad_clip)
        self.optimizer.step()
        self.target_updater.step()
        return float(loss.detach())

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "optimizer": self.optimizer.state_dict(),
                "target_updater": self.target_updater.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.target_updater.load_state_dict(state["target_updater"])

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(self.state_dict(), path)

    def load(self, path: Path) -> None:
        self.load_state_dict(torch.load(path, weights_only=True))  # tensors and plain containers only: never code

    def save_policy(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(self.qnet.state_dict(), path)

    def load_policy(self, path: Path) -> None:
        self.qnet.load_state_dict(torch.load(path, weights_only=True))


def make_agents(env, cfg: AgentConfig) -> list[DQNAgent]:
    agents = []
    for group in env.group_names:
        obs_spec = env.observation_spec[group, "observation"]
        action_spec = env.full_action_spec[group, "action"]
        layout = {"parents": env.observer.parents(group), "n_ders": len(env.observer.group_ders[group]),
                  "messages": MESSAGES if env.observer.communication == "island" else 0}
        agents.append(DQNAgent(group, obs_spec.shape[-1], env.n_actions[group], action_spec, cfg, layout))
    return agents
