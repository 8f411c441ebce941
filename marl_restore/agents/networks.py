"""Q-networks an agent can use (``agent.network``).

``mlp``: TorchRL's ``MLP`` over the whole observation, one output per action (the paper's).

``breakers``: one small MLP shared by all of the agent's breakers scores each breaker's close and open
from that breaker's own features (``env.observation=local``), so what it learns about one breaker
(close it when its section's demand fits the island's spare capacity, weight first) holds for the
others and for demands, weights and capacities it never saw. Per breaker: status, out of service,
section demand, section weight, their product, the open demand and weighted demand of its subtree
(it and every own breaker hanging behind it), whether the breaker it hangs on is closed (1 at the
microgrid's edge), and a one-hot of its index (so breakers may still differ); per agent, shared by
its breakers: its DERs' mean available fraction, mean and largest output fraction, the spare
share of its rating (available times unused), and their mean and largest phase loading (phase
current over the per-phase limit); under ``env.communication=island`` also its island's messages,
and per breaker the forecast of the island reference's phase loading after its close. Outputs in the env's order [close b0, open b0, ...],
then the no-op's value (from the per-agent features) when the env has one.
"""

from __future__ import annotations

import torch
from torchrl.modules import MLP

from ..errors import ConfigError

NETWORKS = ("mlp", "breakers")
CONTEXT = 6  # per-agent features (BreakerQNet.context)


class BreakerQNet(torch.nn.Module):
    """Per-breaker Q-values of one agent from its ``local`` observation and its microgrid's layout."""

    def __init__(self, parents: list[int], n_ders: int, hidden: list[int], messages: int = 0):
        """``messages``: the island's aggregates per agent (0 without communication); with them the
        observation also holds one phase forecast per breaker."""
        super().__init__()
        n = self.n = len(parents)
        self.n_ders, self.messages = n_ders, messages
        self.forecast = 1 if messages else 0
        subtree = torch.zeros(n, n)  # subtree[i, j] = 1: breaker j is i or hangs behind i
        parent = torch.zeros(n, n)  # parent[i, p] = 1: breaker i hangs on p's far section
        for j in range(n):
            k = j
            while k >= 0:
                subtree[k, j] = 1.0
                k = parents[k]
            if parents[j] >= 0:
                parent[j, parents[j]] = 1.0
        self.register_buffer("subtree", subtree)
        self.register_buffer("parent", parent)
        self.register_buffer("edge", (parent.sum(-1) == 0).float())
        self.register_buffer("index", torch.eye(n))
        self.score = MLP(in_features=8 + self.forecast + CONTEXT + messages + n, out_features=2, num_cells=list(hidden), activation_class=torch.nn.ReLU)

    def context(self, obs: torch.Tensor) -> torch.Tensor:
        """[..., CONTEXT + messages]: the agent's DERs' mean available, mean and largest output, spare share,
        mean and largest phase loading; then its island's messages."""
        n, d = self.n, self.n_ders
        heard = obs[..., obs.shape[-1] - self.messages:]  # the island's messages (none without communication)
        if d == 0:
            return torch.cat([obs.new_zeros(*obs.shape[:-1], CONTEXT), heard], -1)
        available, output, phase = (obs[..., 4 * n + k * d:4 * n + (k + 1) * d] for k in range(3))
        own = torch.stack([available.mean(-1), output.mean(-1), output.amax(-1),
                           (available * (1 - output)).mean(-1), phase.mean(-1), phase.amax(-1)], -1)
        return torch.cat([own, heard], -1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        n = self.n
        status, out, demand, weight = (obs[..., k * n:(k + 1) * n] for k in range(4))
        open_demand = (1 - status) * demand
        per_breaker = torch.stack([
            status, out, demand, weight, demand * weight,
            open_demand @ self.subtree.T, (open_demand * weight) @ self.subtree.T,
            status @ self.parent.T + self.edge.expand_as(status),
            *([obs[..., 4 * n + 3 * self.n_ders:5 * n + 3 * self.n_ders]] if self.forecast else [])], -1)
        context = self.context(obs)
        shared = context.unsqueeze(-2).expand(*context.shape[:-1], n, context.shape[-1])
        index = self.index.expand(*obs.shape[:-1], n, n)
        return self.score(torch.cat([per_breaker, shared, index], -1)).flatten(-2)


def make_qnet(network: str, n_obs: int, n_actions: int, hidden: list[int], layout: dict | None = None) -> torch.nn.Module:
    """The agent's Q-network; ``layout`` (``breakers``): its breakers' ``parents`` and ``n_ders``."""
    if network == "mlp":
        return MLP(in_features=n_obs, out_features=n_actions, num_cells=list(hidden), activation_class=torch.nn.ReLU)
    net = BreakerQNet(layout["parents"], layout["n_ders"], hidden, layout.get("messages", 0))
    if (4 + net.forecast) * net.n + 3 * net.n_ders + net.messages != n_obs or 2 * net.n != n_actions:
        raise ConfigError(f"agent.network: breakers needs env.observation=local ({n_obs} inputs, {n_actions} actions)")
    return net
