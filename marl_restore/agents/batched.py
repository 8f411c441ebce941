"""All agents' Q-networks and target networks as stacked parameters: one batched forward, one batched
DQN loss, one Adam step for every agent (``agent.batched: true``).

Each agent keeps its :class:`~marl_restore.agents.dqn.DQNAgent` (replay buffer, the Q-network the
decentralized policy executes, its checkpoint files); :class:`BatchedDQN` holds the same weights
stacked along a leading agent dimension, observations padded with zeros to the widest agent and
actions padded to the largest action space. Padded inputs meet zero weights, padded actions are
masked out (never chosen, never a target), so their weights get no gradient and stay zero: every
agent's slice computes exactly its own network. The loss is TorchRL's ``DQNLoss`` written out for
the stack (masked Q-values, double DQN or the target's max, TD(0) target, mean ``loss_function``),
the gradient clip is per agent (``clip_grad_norm_`` over that agent's parameters), Adam is
elementwise and the target update (hard every ``k_max + 1`` steps like ``HardUpdate``, or soft) is the
same for all agents, so a batched step equals every agent's own step from the same samples.
:meth:`BatchedDQN.sync` writes the stacked weights (and on request the optimizer and target state)
back into the agents.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..config import AgentConfig
from .dqn import large_margin

LOSSES = {"l2": F.mse_loss, "l1": F.l1_loss, "smooth_l1": F.smooth_l1_loss}


def linear_layers(qnet: torch.nn.Module) -> list[torch.nn.Linear]:
    return [m for m in qnet.modules() if isinstance(m, torch.nn.Linear)]


class BatchedDQN:
    """Stacked, padded copies of the agents' online and target Q-networks, trained in one call."""

    def __init__(self, agents, cfg: AgentConfig):
        self.agents, self.cfg, self.names = agents, cfg, [a.name for a in agents]
        self.n_obs = [linear_layers(a.qnet)[0].in_features for a in agents]
        self.n_actions = [linear_layers(a.qnet)[-1].out_features for a in agents]
        self.max_obs, self.max_actions = max(self.n_obs), max(self.n_actions)
        self.params = [p.requires_grad_() for p in self._stack(lambda a: linear_layers(a.qnet))]
        self.target = self._stack(self._target_layers)
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.lr)
        self.counter = getattr(agents[0].target_updater, "counter", 0)
        self.acting: list[BatchedQValues] = []  # policy modules refreshed by sync()
        self.action_mask = torch.zeros(len(agents), self.max_actions, dtype=torch.bool)  # the padding
        for i, n in enumerate(self.n_actions):
            self.action_mask[i, :n] = True

    @staticmethod
    def _target_layers(agent) -> list[torch.nn.Linear]:
        """The agent's target network as Linear layers (a copy of its Q-network holding the target weights)."""
        flat = agent.loss.target_value_network_params.flatten_keys(".")
        clone = [torch.nn.Linear(m.in_features, m.out_features) for m in linear_layers(agent.qnet)]
        names = [n for n, m in agent.qnet.named_modules() if isinstance(m, torch.nn.Linear)]
        with torch.no_grad():
            for layer, name in zip(clone, names):
                layer.weight.copy_(flat[f"module.0.module.{name}.weight"])
                layer.bias.copy_(flat[f"module.0.module.{name}.bias"])
        return clone

    def _stack(self, layers_of) -> list[torch.Tensor]:
        """[W0, b0, W1, b1, ...], each [agents, out, in] / [agents, out], zero-padded."""
        per_agent = [layers_of(a) for a in self.agents]
        out = []
        for k in range(len(per_agent[0])):
            last, first = k == len(per_agent[0]) - 1, k == 0
            rows = self.max_actions if last else per_agent[0][k].out_features
            cols = self.max_obs if first else per_agent[0][k].in_features
            w = torch.zeros(len(self.agents), rows, cols)
            b = torch.zeros(len(self.agents), rows)
            with torch.no_grad():
                for i, layers in enumerate(per_agent):
                    lin = layers[k]
                    w[i, :lin.out_features, :lin.in_features] = lin.weight
                    b[i, :lin.out_features] = lin.bias
            out += [w, b]
        return out

    # ------------------------------------------------------------------ forward
    @staticmethod
    def forward(params: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        """Q-values [agents, batch, max_actions] of padded observations [agents, batch, max_obs]."""
        n = len(params) // 2
        for k in range(n):
            x = torch.baddbmm(params[2 * k + 1].unsqueeze(1), x, params[2 * k].transpose(1, 2))
            if k < n - 1:
                x = torch.relu(x)
        return x

    def pad_obs(self, observations: list[torch.Tensor]) -> torch.Tensor:
        lead = observations[0].shape[:-1]
        x = torch.zeros(len(observations), *lead, self.max_obs)
        for i, o in enumerate(observations):
            x[i, ..., :o.shape[-1]] = o
        return x

    def pad_mask(self, masks: list[torch.Tensor]) -> torch.Tensor:
        lead = masks[0].shape[:-1]
        m = torch.zeros(len(masks), *lead, self.max_actions, dtype=torch.bool)
        for i, mk in enumerate(masks):
            m[i, ..., :mk.shape[-1]] = mk
        return m

    def q_values(self, observations: list[torch.Tensor]) -> torch.Tensor:
        """Online Q-values of each agent's (unpadded) observations, padded to [agents, ..., max_actions]."""
        with torch.no_grad():
            x = self.pad_obs(observations)
            flat = x.reshape(len(self.agents), -1, self.max_obs)
            q = self.forward(self.params, flat)
        return q.reshape(*x.shape[:-1], self.max_actions)

    # ------------------------------------------------------------------ loss and update
    def stack_samples(self, samples: list[TensorDictBase], demos: bool = False) -> dict[str, torch.Tensor]:
        """Per-agent replay samples (same batch size) as padded stacked tensors; ``demos``: demonstration
        samples, with their margin loss's alternatives."""
        get = lambda key: [s.get(k) for s, k in zip(samples, key)]  # noqa: E731
        return {
            "obs": self.pad_obs(get([(n, "observation") for n in self.names])),
            "next_obs": self.pad_obs(get([("next", n, "observation") for n in self.names])),
            "next_mask": self.pad_mask(get([("next", n, "action_mask") for n in self.names])),
            "action": torch.stack([s.get((n, "action")) for s, n in zip(samples, self.names)]).reshape(
                len(self.names), -1, 1),
            "reward": torch.stack([s.get(("next", "reward")) for s in samples]),
            "terminated": torch.stack([s.get(("next", "terminated")) for s in samples]),
            **({"alternatives": self.pad_mask(get([(n, "demo_alternatives") for n in self.names]))} if demos else {}),
        }

    def losses(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Per-agent DQN losses [agents] (TorchRL's DQNLoss, stacked)."""
        q = self.forward(self.params, batch["obs"])
        pred = q.gather(-1, batch["action"]).squeeze(-1)
        with torch.no_grad():
            mask = batch["next_mask"]
            low = torch.finfo(q.dtype).min
            next_target = torch.where(mask, self.forward(self.target, batch["next_obs"]), low)
            if self.cfg.double_dqn:
                next_online = torch.where(mask, self.forward(self.params, batch["next_obs"]), low)
                next_value = next_target.gather(-1, next_online.argmax(-1, keepdim=True))
            else:
                next_value = next_target.gather(-1, next_target.argmax(-1, keepdim=True))
            target = (batch["reward"] + self.cfg.gamma * (~batch["terminated"]).int() * next_value).squeeze(-1)
        return LOSSES[self.cfg.loss_function](pred, target, reduction="none").mean(-1)

    def margin_losses(self, demos: dict[str, torch.Tensor]) -> torch.Tensor:
        """Per-agent large-margin losses [agents] on demonstrations (``DQNAgent.margin_loss``, stacked)."""
        q = self.forward(self.params, demos["obs"])
        return large_margin(q, demos["action"], demos["alternatives"], self.agents[0].demo_margin).mean(-1)

    def step(self, batch: dict[str, torch.Tensor], demos: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        """One gradient step of every agent (with ``demos``: also their TD and margin losses); its losses [agents]."""
        losses = self.losses(batch)
        if demos is not None:
            losses = losses + self.losses(demos) + self.agents[0].demo_weight * self.margin_losses(demos)
        self.optimizer.zero_grad()
        losses.sum().backward()  # agent i's parameters only see agent i's loss
        self._clip()
        self.optimizer.step()
        self._update_target()
        return losses.detach()

    def update(self) -> dict[str, float]:
        """Sample every agent's buffer and demonstrations (in agent order, as the per-agent loop does)
        and take one step."""
        samples, demos = [], []
        for a in self.agents:
            samples.append(a.buffer.sample())
            if a.demos is not None:
                demos.append(a.demos.sample())
        losses = self.step(self.stack_samples(samples), self.stack_samples(demos, demos=True) if demos else None)
        return dict(zip(self.names, losses.tolist()))

    def _clip(self) -> None:
        """``clip_grad_norm_(agent's parameters, grad_clip)`` per agent."""
        grads = [p.grad for p in self.params]
        norms = torch.stack([torch.linalg.vector_norm(g.reshape(len(self.agents), -1), 2.0, dim=1) for g in grads])
        total = torch.linalg.vector_norm(norms, 2.0, dim=0)
        coef = torch.clamp(self.cfg.grad_clip / (total + 1e-6), max=1.0)
        for g in grads:
            g.mul_(coef.view(-1, *([1] * (g.ndim - 1))))

    def _update_target(self) -> None:
        with torch.no_grad():
            if self.cfg.target_update == "hard":
                if self.counter == self.cfg.k_max:
                    for t, p in zip(self.target, self.params):
                        t.copy_(p)
                    self.counter = 0
                else:
                    self.counter += 1
            else:
                for t, p in zip(self.target, self.params):
                    t.lerp_(p, self.cfg.tau)

    # ------------------------------------------------------------------ back into the agents
    def sync(self, full: bool = False) -> None:
        """The stacked Q-network weights into every agent's Q-network; ``full``: also its target
        network, target-update counter and Adam state (what a checkpoint saves)."""
        for module in self.acting:
            module.load_(self.params)
        with torch.no_grad():
            for i, agent in enumerate(self.agents):
                for k, lin in enumerate(linear_layers(agent.qnet)):
                    lin.weight.copy_(self.params[2 * k][i, :lin.out_features, :lin.in_features])
                    lin.bias.copy_(self.params[2 * k + 1][i, :lin.out_features])
                if not full:
                    continue
                flat = agent.loss.target_value_network_params.flatten_keys(".")
                names = [n for n, m in agent.qnet.named_modules() if isinstance(m, torch.nn.Linear)]
                for k, (lin, name) in enumerate(zip(linear_layers(agent.qnet), names)):
                    flat[f"module.0.module.{name}.weight"].data.copy_(
                        self.target[2 * k][i, :lin.out_features, :lin.in_features])
                    flat[f"module.0.module.{name}.bias"].data.copy_(self.target[2 * k + 1][i, :lin.out_features])
                if hasattr(agent.target_updater, "counter"):
                    agent.target_updater.counter = self.counter
                self._sync_adam(i, agent)

    def reload(self) -> None:
        """The agents' Q-networks, target networks, target-update counter and Adam state back into the stack
        (a resumed run: the inverse of ``sync(full=True)``); the acting modules refreshed."""
        with torch.no_grad():
            for own, saved in zip(self.params, self._stack(lambda a: linear_layers(a.qnet))):
                own.copy_(saved)
            for own, saved in zip(self.target, self._stack(self._target_layers)):
                own.copy_(saved)
        self.counter = getattr(self.agents[0].target_updater, "counter", 0)
        self.optimizer.state.clear()
        for k, stacked in enumerate(self.params):
            states = [a.optimizer.state.get([p for lin in linear_layers(a.qnet) for p in (lin.weight, lin.bias)][k])
                      for a in self.agents]
            if not all(states):
                continue
            moments = {}
            for name in ("exp_avg", "exp_avg_sq"):  # padding: zero gradients, so zero moments
                moments[name] = torch.zeros_like(stacked)
                for i, state in enumerate(states):
                    moments[name][(i,) + tuple(slice(0, s) for s in state[name].shape)] = state[name]
            self.optimizer.state[stacked] = {"step": states[0]["step"].clone(), **moments}
        for module in self.acting:
            module.load_(self.params)

    def _sync_adam(self, i: int, agent) -> None:
        own = [p for lin in linear_layers(agent.qnet) for p in (lin.weight, lin.bias)]
        for k, p in enumerate(own):
            state = self.optimizer.state.get(self.params[k])
            if not state:
                continue
            index = (i,) + tuple(slice(0, s) for s in p.shape)
            agent.optimizer.state[p] = {"step": state["step"].clone(), "exp_avg": state["exp_avg"][index].clone(),
                                        "exp_avg_sq": state["exp_avg_sq"][index].clone()}


class BatchedQValues(TensorDictModuleBase):
    """The collection policy's Q-values for every agent in one batched forward: ``(group, action_value)``
    (masked entries at finfo.min, as QValueActor writes them), ``(group, chosen_action_value)`` and the
    greedy ``(group, action)``. Holds its own copy of the stacked weights (buffers, so TorchRL's
    collectors can send them to worker processes); :meth:`load_` refreshes them."""

    def __init__(self, names: list[str], n_actions: list[int], params: list[torch.Tensor]):
        super().__init__()
        self.names, self.n_actions = list(names), list(n_actions)
        self.max_obs = params[0].shape[-1]
        for k, p in enumerate(params):
            self.register_buffer(f"p{k}", p.detach().clone())
        self.n_params = len(params)
        self.in_keys = [(g, k) for g in self.names for k in ("observation", "action_mask")]
        self.out_keys = [(g, k) for g in self.names for k in ("action", "action_value", "chosen_action_value")]

    @classmethod
    def of(cls, learner: BatchedDQN) -> "BatchedQValues":
        module = cls(learner.names, learner.n_actions, learner.params)
        learner.acting.append(module)
        return module

    def params(self) -> list[torch.Tensor]:
        return [getattr(self, f"p{k}") for k in range(self.n_params)]

    def load_(self, params: list[torch.Tensor]) -> None:
        with torch.no_grad():
            for own, p in zip(self.params(), params):
                own.copy_(p)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            obs = [td.get((g, "observation")) for g in self.names]
            x = torch.zeros(len(obs), *obs[0].shape[:-1], self.max_obs)
            for i, o in enumerate(obs):
                x[i, ..., :o.shape[-1]] = o
            q = BatchedDQN.forward(self.params(), x.reshape(len(obs), -1, self.max_obs)).reshape(*x.shape[:-1], -1)
        for i, g in enumerate(self.names):
            mask = td.get((g, "action_mask"))
            values = torch.where(mask, q[i, ..., :self.n_actions[i]], torch.finfo(q.dtype).min)
            action = values.argmax(-1)
            td.set((g, "action_value"), values)
            td.set((g, "action"), action)
            td.set((g, "chosen_action_value"), values.gather(-1, action.unsqueeze(-1)))
        return td
