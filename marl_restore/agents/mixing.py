"""Centralized training with decentralized execution by value decomposition (``agent.algorithm=vdn``):
TorchRL's ``QMixerLoss`` with ``VDNMixer`` over the agents' own Q-networks (the team's value is the sum
of the agents' chosen values).

Each agent keeps its :class:`~marl_restore.agents.dqn.DQNAgent`: its Q-network is the one the
decentralized policy executes and the one this learner trains (the stacked network below holds the
same modules). Joint transitions go to one replay buffer: every agent's observation padded with
zeros to the widest, its action, its mask padded with False to the largest action space (padded
actions are never chosen), the shared reward. The team's TD target is TorchRL's: the mixed target
values of each agent's best masked next action. With demonstrations, each update adds the loss on
a sample of the joint teacher transitions, the island margin (:meth:`MixingLearner.island_margin`: the
teacher's close above every close any agent of its island could ask for, a centralized training
signal) and each agent's own large-margin loss on its part of them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import QValueModule, VDNMixer
from torchrl.objectives import HardUpdate, SoftUpdate
from torchrl.objectives.multiagent import QMixerLoss

from ..config import AgentConfig



class StackedQ(torch.nn.Module):
    """[..., agents, max_obs] -> [..., agents, max_actions]: each agent's Q-network on its own slice."""

    def __init__(self, qnets: list[torch.nn.Module], n_obs: list[int], n_actions: list[int]):
        super().__init__()
        self.qnets = torch.nn.ModuleList(qnets)
        self.n_obs, self.n_actions, self.max_actions = n_obs, n_actions, max(n_actions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.stack([F.pad(q(obs[..., i, :n]), (0, self.max_actions - a))
                            for i, (q, n, a) in enumerate(zip(self.qnets, self.n_obs, self.n_actions))], -2)


class MixingLearner:
    """``agent.algorithm=vdn`` over ``agents`` (their Q-networks trained in place)."""

    def __init__(self, agents, env, cfg: AgentConfig):
        self.agents, self.cfg, self.names = agents, cfg, [a.name for a in agents]
        self.advantage = env.config.bids == "advantage"  # what the island's bids compare
        self.actions = env.actions
        self.n_obs = [env.observation_spec[g, "observation"].shape[-1] for g in self.names]
        self.n_actions = [env.n_actions[g] for g in self.names]
        self.max_obs, self.max_actions = max(self.n_obs), max(self.n_actions)
        self.stacked = StackedQ([a.qnet for a in agents], self.n_obs, self.n_actions)
        local = TensorDictSequential(
            TensorDictModule(self.stacked, in_keys=[("agents", "observation")], out_keys=[("agents", "action_value")]),
            QValueModule(action_space="categorical", action_value_key=("agents", "action_value"),
                         action_mask_key=("agents", "action_mask"),
                         out_keys=[("agents", "action"), ("agents", "action_value"), ("agents", "chosen_action_value")]))
        mixer = TensorDictModule(VDNMixer(n_agents=len(agents), device="cpu"),
                                 in_keys=[("agents", "chosen_action_value")], out_keys=["chosen_action_value"])
        self.loss = QMixerLoss(local, mixer, delay_value=True, loss_function=cfg.loss_function, action_space="categorical")
        self.loss.set_keys(reward="reward", done="done", terminated="terminated")
        self.loss.make_value_estimator(gamma=cfg.gamma)
        self.target_updater = (HardUpdate(self.loss, value_network_update_interval=cfg.k_max)
                               if cfg.target_update == "hard" else SoftUpdate(self.loss, tau=cfg.tau))
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=cfg.lr)
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size), batch_size=cfg.batch_size)
        self.demos = None

    def joint(self, batch: TensorDictBase) -> TensorDictBase:
        """The joint transitions of collected (or teacher) episodes [..., T], flat."""
        batch = batch.reshape(-1)
        steps = batch.shape[0]

        def agents(td: TensorDictBase) -> TensorDict:
            obs = torch.stack([F.pad(td[g, "observation"], (0, self.max_obs - n)) for g, n in zip(self.names, self.n_obs)], 1)
            mask = torch.stack([F.pad(td[g, "action_mask"], (0, self.max_actions - a), value=False)
                                for g, a in zip(self.names, self.n_actions)], 1)
            return TensorDict({"observation": obs, "action_mask": mask}, [steps, len(self.names)])

        now, nxt = agents(batch), agents(batch["next"])
        now["action"] = torch.stack([batch[g, "action"] for g in self.names], 1)
        if (self.names[0], "demo_island") in batch.keys(True):  # teacher episodes: what the island margin ranks
            now["demo_island"] = torch.stack([batch[g, "demo_island"] for g in self.names], 1)
            now["demo_askable"] = torch.stack([F.pad(batch[g, "demo_askable"], (0, self.max_actions - a), value=False)
                                               for g, a in zip(self.names, self.n_actions)], 1)
            now["stays"] = torch.stack([F.pad(self.actions.stays(g, batch["breaker_state"]), (0, self.max_actions - a),
                                              value=False) for g, a in zip(self.names, self.n_actions)], 1)
        return TensorDict({
            "agents": now,
            "next": TensorDict({"agents": nxt, "reward": batch["next", "reward"], "done": batch["next", "done"],
                                "terminated": batch["next", "terminated"]}, [steps]),
        }, [steps])

    def extend(self, batch: TensorDictBase) -> None:
        self.buffer.extend(self.joint(batch))

    def demonstrate(self, episodes: TensorDictBase, margin: float, weight: float) -> None:
        """Teacher episodes (each agent also keeps its own part for its margin loss: ``DQNAgent.demonstrate``)."""
        self.margin, self.weight = margin, weight
        steps = self.joint(episodes)
        self.demos = TensorDictReplayBuffer(storage=LazyTensorStorage(len(steps)), batch_size=self.cfg.batch_size)
        self.demos.extend(steps)

    def island_margin(self, demo: TensorDictBase) -> torch.Tensor:
        """The centralized large-margin loss: where the teacher's close is an agent's, its bid (its value, with
        ``env.bids=advantage`` over staying) must be ``margin`` above that of every action any agent of that
        island could ask for, so the island's highest bid is the teacher's close."""
        q = self.stacked(demo["agents", "observation"])  # [B, N, A]
        if self.advantage:  # every agent has a stay: each breaker has a redundant action
            q = q - torch.where(demo["agents", "stays"], q, -torch.inf).amax(-1, keepdim=True)
        action, island = demo["agents", "action"], demo["agents", "demo_island"]
        askable = demo["agents", "demo_askable"]
        chosen = q.gather(-1, action.unsqueeze(-1)).squeeze(-1)  # [B, N]
        acting = askable.gather(-1, action.unsqueeze(-1)).squeeze(-1)  # the teacher's switching agents
        same = island.unsqueeze(-1) == island.unsqueeze(-2)  # [B, i, j]
        n, a = q.shape[-2:]
        own = torch.eye(n, dtype=torch.bool).unsqueeze(-1) & (torch.arange(a) == action.unsqueeze(-1)).unsqueeze(-2)
        rivals = same.unsqueeze(-1) & askable.unsqueeze(1) & ~own  # [B, i, j, A]: not agent i's teacher action
        best = torch.where(rivals, q.unsqueeze(1) + self.margin, -torch.inf).flatten(-2).amax(-1)
        excess = torch.clamp(best - chosen, min=0.0)
        return excess[acting].mean() if acting.any() else q.sum() * 0.0

    def update(self) -> dict[str, float]:
        loss = self.loss(self.buffer.sample())["loss"]
        if self.demos is not None:
            demo = self.demos.sample()
            loss = loss + self.loss(demo)["loss"] + self.weight * self.island_margin(demo)
            for agent in self.agents:
                loss = loss + agent.demo_weight * agent.margin_loss(agent.demos.sample())
        self.optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.loss.parameters(), self.cfg.grad_clip)
        self.optimizer.step()
        self.target_updater.step()
        return {"team": float(loss.detach())}

    def sync(self, full: bool = False) -> None:
        """Nothing to write back: the agents' Q-networks are trained in place."""
