"""Collection across processes or machines (``collector.workers``, ``collector=ray``).

``workers: 1`` on ``local`` is the in-process TorchRL ``Collector`` with the selector (epsilon-greedy
plus the joint repair) as the policy's last module: :func:`marl_restore.loops.learner.make_learner`.
Otherwise each worker builds its own env (own OpenDSS engine, own joint-validity oracle, scenario
stream ``index, index + W, ...``) wrapped in a :class:`JointSelection` transform that runs the selector
before each step, so the repair runs where the env lives; the policy sent to the workers is the
agents' stacked Q-network forward (:class:`~marl_restore.agents.batched.BatchedQValues`) plus epsilon,
so masks and repair stay exact. Worker ``k``'s selector is seeded ``seed + k``: one worker draws what
the in-process selector draws, so ``workers: 1`` through this path gives the in-process results
exactly (tested). Each batch holds one episode per worker, shape ``[workers, horizon]``; every step
also carries the worker selector's generator state (``selector_state``), so a checkpoint holds each
worker's randomness and a resumed run continues it exactly.
"""

from __future__ import annotations

import functools
import math
import os

import torch
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.data import Unbounded
from torchrl.envs import Transform, TransformedEnv

from ..agents import JointEpsilonGreedy
from ..agents.batched import BatchedDQN, BatchedQValues, linear_layers
from ..config import Config
from ..env import make_env


def make_selector(env, cfg: Config, seed: int) -> JointEpsilonGreedy:
    tcfg = cfg.train
    repair = env.is_joint_valid if (env.masked and tcfg.repair) else None
    island = env.config.communication == "island"
    return JointEpsilonGreedy(env.group_names, env.actions.stay, repair, seed=seed,
                              schedule=(tcfg.eps_max, tcfg.eps_min, tcfg.eps_decay),
                              islands=env.observer.islands if island else None,
                              actions=env.actions if island else None, advantage=env.config.bids == "advantage")


STATE = "selector_state"
STATE_SIZE = torch.Generator().get_state().numel()


class JointSelection(Transform):
    """A worker env's joint action selection: before each step, the selector (epsilon-greedy and the joint
    repair on this env's own oracle) picks the executed joint action from the policy's Q-values and
    ``epsilon`` and writes it over the policy's (in place: the collector stores tensors it shares with
    the step's input); each step's output carries the selector's generator state (``selector_state``)."""

    def __init__(self, selector: JointEpsilonGreedy, probe: bool):
        super().__init__(in_keys=[], out_keys=[STATE])
        self.selector = selector
        # The in-process Collector runs its policy once on the first observation to learn its output keys,
        # a draw from the selector's generator; ``probe`` repeats that before the first step, so one
        # worker draws exactly what the in-process selector draws (not on a resume: the state is saved after it).
        self.probe = probe

    def _inv_call(self, tensordict):
        if "epsilon" in tensordict.keys():
            self.selector.eps = float(tensordict.get("epsilon"))
            if self.probe:
                self.selector(tensordict.copy())
                self.probe = False
            chosen = self.selector(tensordict.copy())
            for key in self.selector.out_keys:  # the actions and repair_rounds
                tensordict.get(key).copy_(chosen.get(key))
        return tensordict

    def _state(self, out):
        out.set(STATE, self.selector.generator.get_state())
        return out

    def _step(self, tensordict, next_tensordict):
        return self._state(next_tensordict)

    def _reset(self, tensordict, tensordict_reset):
        return self._state(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        observation_spec[STATE] = Unbounded((STATE_SIZE,), dtype=torch.uint8)
        return observation_spec


def worker_env(cfg: Config, index: int, workers: int, first: int | None = None, state: torch.Tensor | None = None):
    """Worker ``index`` of ``workers``: its env with its selector (picklable through functools.partial);
    a resumed run gives the first scenario index (``first``) and the selector's generator ``state``."""
    env = make_env(cfg)
    env.episode_index, env.episode_stride = index if first is None else first, workers
    selector = make_selector(env, cfg, cfg.seed + index)
    if state is not None:
        selector.generator.set_state(state)
    return TransformedEnv(env, JointSelection(selector, probe=state is None))


class Epsilon(TensorDictModuleBase):
    """Writes the current epsilon (a float64 buffer, sent to the workers with the weights) and a
    placeholder for what the worker's :class:`JointSelection` writes, ``repair_rounds``."""

    def __init__(self, eps: float):
        super().__init__()
        self.register_buffer("eps", torch.tensor(eps, dtype=torch.float64))
        self.in_keys, self.out_keys = [], ["epsilon", "repair_rounds"]

    def forward(self, td):
        td.set("epsilon", self.eps.clone())
        td.set("repair_rounds", torch.zeros(1, dtype=torch.int64))
        return td


def stacked_shapes(agents, batched: BatchedDQN | None):
    """(names, n_actions, stacked parameter shapes) of the acting policy."""
    if batched is not None:
        return batched.names, batched.n_actions, [tuple(p.shape) for p in batched.params]
    n_obs = max(linear_layers(a.qnet)[0].in_features for a in agents)
    n_act = [linear_layers(a.qnet)[-1].out_features for a in agents]
    shapes, layers = [], linear_layers(agents[0].qnet)
    for k, lin in enumerate(layers):
        rows = max(n_act) if k == len(layers) - 1 else lin.out_features
        cols = n_obs if k == 0 else lin.in_features
        shapes += [(len(agents), rows, cols), (len(agents), rows)]
    return [a.name for a in agents], n_act, shapes


def acting_policy(names, n_actions, shapes, eps: float = 1.0) -> TensorDictSequential:
    """A worker's policy: zeros until the first weight update."""
    return TensorDictSequential(BatchedQValues(names, n_actions, [torch.zeros(s) for s in shapes]), Epsilon(eps))


def agent_params(agents, shapes) -> list[torch.Tensor]:
    """Per-agent Q-networks (agent.batched: false) as stacked, padded parameters."""
    out = [torch.zeros(s) for s in shapes]
    with torch.no_grad():
        for i, a in enumerate(agents):
            for k, lin in enumerate(linear_layers(a.qnet)):
                out[2 * k][i, :lin.out_features, :lin.in_features] = lin.weight
                out[2 * k + 1][i, :lin.out_features] = lin.bias
    return out


class WorkerCollection:
    """``workers`` env copies behind TorchRL's MultiSyncCollector (local) or RayCollector (ray).

    With ``collector.overlap`` the workers collect the next batch while the learner trains on the one
    just collected: batch ``n + 1`` is collected with the weights learned up to batch ``n - 1`` (and that
    epsilon), a lag of one batch that keeps collection deterministic (batches stack in worker order)."""

    def __init__(self, env, cfg: Config, agents, batched: BatchedDQN | None, selector, episodes: int,
                 resume: dict | None = None):
        """``resume``: a checkpoint's :meth:`state` (with ``done``, the episodes it holds): the workers
        continue their scenario streams and selector generators from there (weights: :meth:`push`)."""
        self.cfg, self.agents, self.batched, self.selector = cfg, agents, batched, selector
        self.workers = w = cfg.collector.workers
        self.overlap = cfg.collector.overlap and cfg.collector.backend == "local"
        self.states = None if resume is None else resume["selector_states"]
        self.saved = resume["policy"] if resume is not None and self.overlap else None
        self.in_flight = False
        names, n_actions, self.shapes = stacked_shapes(agents, batched)
        self.policy = acting_policy(names, n_actions, self.shapes, selector.eps)
        self.refresh_local()
        factory = functools.partial(acting_policy, names, n_actions, self.shapes)
        envs = [functools.partial(worker_env, cfg, k, w) if resume is None else
                functools.partial(worker_env, cfg, k, w, k + resume["done"], self.states[k].clone()) for k in range(w)]
        frames = w * env.horizon
        total = math.ceil(episodes / w) * frames
        if cfg.collector.backend == "ray":
            self.collector = ray_collector(envs, self.policy, factory, frames, total, cfg)
        else:
            from torchrl.collectors import MultiSyncCollector

            self.collector = MultiSyncCollector(envs, self.policy, policy_factory=[factory] * w,
                                                frames_per_batch=frames, total_frames=total, cat_results="stack",
                                                auto_register_policy_transforms=False,
                                                num_threads=cfg.train.torch_threads, num_sub_threads=1)
            # (num_threads: the learner keeps train.torch_threads; the collector's default is one per worker)
        # no collector.set_seed: the multi-process collectors reset every env after seeding, which would
        # skip a scenario; the workers' randomness is their selectors' generators (seed + index)
        if resume is None:
            self.push()  # a resumed run pushes once restored

    def refresh_local(self) -> None:
        q, eps = self.policy[0], self.policy[1]
        q.load_(self.batched.params if self.batched is not None else agent_params(self.agents, self.shapes))
        eps.eps.fill_(self.selector.eps)

    def push(self) -> None:
        """The current weights and epsilon to every worker; with a batch in flight (``overlap``), before the
        next request instead. A resumed overlapped run first sends the weights its checkpoint's batch in
        flight was collected with."""
        if self.in_flight:
            return
        if self.saved is not None:
            self.policy.load_state_dict(self.saved)
            self.saved = None
        else:
            self.refresh_local()
        self.collector.update_policy_weights_(self.policy)

    def _arrived(self, batch):
        batch = batch.reshape(self.workers, -1)
        self.states = batch["next", STATE][:, -1].clone()
        return batch

    def __iter__(self):
        batches = iter(self.collector)
        if not self.overlap:
            for batch in batches:
                yield self._arrived(batch)
            return
        from concurrent.futures import ThreadPoolExecutor

        done = object()
        with ThreadPoolExecutor(1, thread_name_prefix="collect") as pool:
            pending, self.in_flight = pool.submit(next, batches, done), True
            while (batch := pending.result()) is not done:
                self.in_flight = False
                self.push()  # the weights learned up to the previous batch, for the batch after this one
                pending, self.in_flight = pool.submit(next, batches, done), True
                yield self._arrived(batch)
            self.in_flight = False

    def state(self) -> dict:
        """What a checkpoint keeps of the workers: their selectors' generator states after the last batch
        and (``overlap``) the weights and epsilon of the batch in flight."""
        out = {"selector_states": self.states}
        if self.overlap:
            out["policy"] = {k: v.clone() for k, v in self.policy.state_dict().items()}
        return out

    def shutdown(self) -> None:
        threads = torch.get_num_threads()
        self.collector.shutdown()
        torch.set_num_threads(threads)  # the multi-process collectors' shutdown hands the workers' threads back


def ray_collector(envs, policy, factory, frames: int, total: int, cfg: Config):
    """TorchRL's RayCollector: one Ray actor per worker running a ``Collector`` on its env."""
    try:
        from torchrl.collectors import Collector
        from torchrl.collectors.distributed import RayCollector
        import ray  # noqa: F401
    except ImportError as exc:
        from ..errors import ConfigError

        raise ConfigError(f"collector.backend: ray needs the 'ray' extra (pip install 'marl_restore[ray]'): {exc}")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage report leaves the machine
    init = {"address": cfg.collector.ray_address} if cfg.collector.ray_address else {
        "num_cpus": cfg.collector.workers, "include_dashboard": False, "_node_ip_address": "127.0.0.1"}
    return RayCollector(envs, policy, collector_class=Collector, policy_factory=factory,
                        collector_kwargs={"auto_register_policy_transforms": False},
                        remote_configs={"num_cpus": 1}, num_collectors=len(envs), frames_per_batch=frames,
                        total_frames=total, sync=True, ray_init_config=init)
