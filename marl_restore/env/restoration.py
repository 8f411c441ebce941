"""The restoration MDP as a TorchRL environment over :class:`marl_restore.grid.RestorationGrid`.

One TorchRL group per agent. Multi-agent: one agent per microgrid, named after it in the spec;
single-agent: one group ``"central"`` that controls every breaker. Per group:

- ``(group, "observation")``: float32, what the agent measures in its own microgrid (``observation``:
  ``paper``, its breakers' status, 1 = closed, spec order; ``local``, more: :mod:`.observations`).
- ``(group, "action")``: Categorical index into [close b0, open b0, close b1, open b1, ...]
  (the paper's order).
- ``(group, "action_mask")``: bool, which actions are valid now. An action is valid when applying
  it alone (every other breaker unchanged) leaves a feasible grid; a redundant action (close a
  closed breaker) changes nothing and is valid. Unmasked mode emits all-True masks.

At the root: the shared ``reward``, ``done``/``terminated``/``truncated``, and per step
``restored_kw`` (served, OpenDSS), ``restored_weighted`` (the objective), ``violation`` (this
step's joint action broke a constraint), ``violation_count`` (in this episode) and
``breaker_state`` (the full state; for logging and the repair step, not for the agents).

The reward (``reward: level``) is the paper's normalized one: restored weighted load over the case's
total weighted load (within [0, 1] with priorities and always-on core loads; with unit weights and no
core loads, the paper's sum of restored P_ij over sum of P_ij), every step. ``reward: gain`` gives the
step's increase of that share instead, so an episode's undiscounted return is the share restored at
its end: the evaluation's objective, not the time the load spent restored.
A joint action that breaks a constraint is rolled back and rewarded with ``penalty`` (the paper's
M) in both modes, so the grid never stays in a violating state. Episodes start from the post-outage state and are truncated after
``horizon`` steps. With a scenario sampler each reset draws the next scenario of its (training)
stream; masks, the budget screen, the joint oracle and every cache follow the active scenario.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..config import Config, EnvConfig, group_defaults, merged
from ..errors import ConfigError
from ..grid import FeederSpec, RestorationGrid, SpecError
from ..grid.scenario import ScenarioSampler, draw_scenario
from .actions import JointActions
from .observations import Observer

CENTRAL = "central"
ROOT_KEYS = ("restored_kw", "restored_weighted", "violation", "violation_count", "breaker_state", "turn",
             "reward", "done", "terminated", "truncated", "next")


def make_env(cfg: Config, grid: RestorationGrid | None = None) -> "RestorationEnv":
    """The env of a config's ``feeder``, ``feeders``, ``env`` and ``scenario`` sections (training draws
    from the train split, seeded by ``seed``), with its own OpenDSS engine (or on ``grid``)."""
    return RestorationEnv(grid or RestorationGrid.from_config(cfg), cfg.env, scenario=sampler(cfg, "train", cfg.seed))


def sampler(cfg: Config, split: str, seed: int) -> ScenarioSampler | None:
    """The ``scenario`` section's distribution for one split and seed; None when it is ``fixed``."""
    s = cfg.scenario
    if s.kind == "fixed":
        return None
    return ScenarioSampler(der_available=tuple(s.der_available), load_scale=tuple(s.load_scale),
                           priority_probability=s.priority_probability, priority_weight=tuple(s.priority_weight),
                           stuck_open=s.stuck_open, faulted=s.faulted, seed=seed, split=split)


def env_factory(cfg: Config):
    """A picklable no-argument callable that builds the env: for SerialEnv, ParallelEnv and collectors."""
    return functools.partial(make_env, cfg)


class RestorationEnv(EnvBase):
    """Breaker-switching restoration on one feeder; owns its OpenDSS engine (build it per process).

    Args:
        grid: a ``RestorationGrid``, a ``FeederSpec``, or a bundled spec name / YAML path.
        config: the ``env`` config (:class:`marl_restore.config.EnvConfig`); ``None`` takes
            ``conf/env/default.yaml``. Its keys: ``horizon`` (steps per episode); ``masked`` (emit the
            grid's action masks, else all-True masks: the paper's "pure" agents); ``mask_check``
            (``power_flow``: the exact budget screen, then an OpenDSS solve per candidate flip, so the
            mask is exact; ``budget``: the screen alone, the remaining limits enforced by the joint
            check the repair step makes, ``is_joint_valid``, as in the paper's Algorithm 1);
            ``single_agent`` (one group ``"central"`` controlling every breaker); ``penalty`` (reward M
            of a joint action that breaks a constraint, which is rolled back); ``communication``
            (``none``: fully decentralized; ``island``: the island messages of :mod:`.observations` and
            one switching per island and step, the island's best bid).
        grid_kwargs: keyword arguments for ``RestorationGrid`` when ``grid`` is not a grid object.
        scenario: a :class:`marl_restore.grid.scenario.ScenarioSampler`; each reset draws its next
            scenario (None: the grid's active one, the spec's case unless set otherwise).
        seed: seed of the generator ``rand_action`` uses; ``None`` draws one from torch's global RNG.
        **overrides: keys of ``config`` to replace (``RestorationEnv("ieee13", masked=False)``).
    """

    batch_locked = True

    def __init__(self, grid: RestorationGrid | FeederSpec | str | Path = "ieee13", config: EnvConfig | None = None, *,
                 scenario: ScenarioSampler | None = None, grid_kwargs: Mapping | None = None, seed: int | None = None,
                 **overrides):
        super().__init__(device="cpu", batch_size=())
        config = group_defaults(EnvConfig, "env/default.yaml", **overrides) if config is None else (
            merged(config, "env.", overrides) if overrides else config)
        if isinstance(grid, RestorationGrid):
            if grid_kwargs:
                raise ConfigError("grid_kwargs: only used when the env builds its own grid")
            self.grid = grid
        else:
            self.grid = RestorationGrid(grid, **dict(grid_kwargs or {}))
        self.config = config
        self.horizon, self.masked, self.single_agent = config.horizon, config.masked, config.single_agent
        self.penalty, self.mask_check, self.opening = config.penalty, config.mask_check, config.opening
        self.sampler, self.episode_index = scenario, 0
        self.episode_stride = 1  # a worker of W draws scenarios index, index + W, ... (loops.collection)

        g = self.grid
        n = len(g.breaker_names)
        if self.single_agent:
            group_breakers = {CENTRAL: list(range(n))}
        else:
            group_breakers = dict(zip(g.microgrid_names, g.microgrid_breakers))
            for name in group_breakers:
                if name in ROOT_KEYS:
                    raise SpecError(f"{g.spec.source}: microgrids: name '{name}' is reserved by the environment")
        self.actions = JointActions(group_breakers)
        der_index = {name: i for i, name in enumerate(g.der_names)}
        group_ders = ({CENTRAL: list(range(len(g.der_names)))} if self.single_agent else
                      {mg.name: [der_index[d] for d in mg.ders] for mg in g.spec.microgrids})
        self.observer = Observer(g, self.actions, config.observation, group_ders, config.communication)
        self._reward_total = g.total_weighted
        self.group_breakers, self.group_names = self.actions.group_breakers, self.actions.group_names
        self.n_actions = self.actions.n_actions
        self._feeder_mask = functools.lru_cache(maxsize=g.cache_info().maxsize)(
            lambda key, state: self._solve_feeder_mask(state))
        self._make_specs(n)

        self._rng = torch.Generator()
        self._set_seed(int(torch.randint(0, 2**62, ())) if seed is None else seed)
        self._state = g.post_outage_state
        self._result = g.evaluate(self._state)
        self._t = 0
        self._violations = 0

    # ------------------------------------------------------------------ specs
    def _make_specs(self, n: int) -> None:
        observation = (lambda k: Binary(self.observer.size(k), dtype=torch.float32)) if self.observer.kind == "paper" \
            else (lambda k: Unbounded((self.observer.size(k),), dtype=torch.float32))
        groups = {k: Composite(observation=observation(k), action_mask=Binary(self.n_actions[k], dtype=torch.bool))
                  for k in self.group_names}
        self.observation_spec = Composite(
            **groups,
            restored_kw=Unbounded((1,), dtype=torch.float32),
            restored_weighted=Unbounded((1,), dtype=torch.float32),
            violation=Categorical(2, (1,), dtype=torch.bool),
            violation_count=Unbounded((1,), dtype=torch.int64),
            breaker_state=Binary(n, dtype=torch.int8),
        )
        self.action_spec = Composite(
            {k: Composite(action=Categorical(self.n_actions[k])) for k in self.group_names})
        self.reward_spec = Unbounded((1,), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, (1,), dtype=torch.bool),
            terminated=Categorical(2, (1,), dtype=torch.bool),
            truncated=Categorical(2, (1,), dtype=torch.bool),
        )

    # ------------------------------------------------------------------ masks and the joint oracle
    def _solve_feeder_mask(self, state: tuple[int, ...]) -> np.ndarray:
        """[close b0, open b0, ...] validity for the whole feeder, one cached check per breaker."""
        closed = np.array(state, dtype=bool)
        if self.mask_check == "power_flow":
            flip_ok = np.array([self.grid.is_feasible(state[:i] + (1 - s,) + state[i + 1:])
                                for i, s in enumerate(state)], dtype=bool)
        else:
            flip_ok = self.grid.flips_within_budget(state)
            if self.observer.forecasts:  # the island's phase forecast screens the closes too
                flip_ok &= self.observer.phase_fits(state, self.grid.evaluate(state))
        return np.stack([closed | flip_ok, ~closed | flip_ok], axis=1).reshape(-1)

    def action_masks(self, state: Sequence[int] | torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Per-group bool masks for ``state`` (default: the current state); all True when unmasked
        (but for opening a closed breaker when ``opening`` is off: that action does not exist then)."""
        current = self._current(state)
        if self.opening and not self.masked:
            masks = self.actions.masks(None)
        else:
            feeder = self._feeder_mask(self.grid.scenario.key, current) if self.masked else np.ones(2 * len(current), bool)
            if not self.opening:
                feeder = feeder.copy()  # the cached mask stays as solved
                feeder[1::2] &= ~np.asarray(current, dtype=bool)
            masks = self.actions.masks(feeder)
        return masks

    def joint_next_state(self, actions, state: Sequence[int] | torch.Tensor | None = None) -> tuple[int, ...]:
        """The breaker state after one joint action, without touching the env.

        ``actions``: a mapping group -> action index (int or tensor), a TensorDict holding
        ``(group, "action")``, or a sequence of indices in ``group_names`` order.
        ``state``: the state to act on (e.g. a row of ``breaker_state``); default the current one.
        """
        return self.actions.next_state(self._action_indices(actions), self._current(state))

    def is_joint_valid(self, actions, state: Sequence[int] | torch.Tensor | None = None) -> bool:
        """Whether the joint action leads to a feasible grid (cached power flow)."""
        return self.grid.is_feasible(self.joint_next_state(actions, state))

    def _action_indices(self, actions) -> list[int]:
        if isinstance(actions, TensorDictBase):
            return [int(actions.get((k, "action"))) for k in self.group_names]
        if isinstance(actions, Mapping):
            missing = set(self.group_names) - set(actions)
            if missing:
                raise ValueError(f"joint action lacks groups {sorted(missing)}")
            return [int(actions[k]) for k in self.group_names]
        actions = [int(a) for a in actions]
        if len(actions) != len(self.group_names):
            raise ValueError(f"joint action has {len(actions)} entries, the env has {len(self.group_names)} groups")
        return actions

    def _current(self, state) -> tuple[int, ...]:
        if state is None:
            return self._state
        if isinstance(state, torch.Tensor):
            state = state.reshape(-1).tolist()
        state = tuple(int(s) for s in state)
        if len(state) != len(self.grid.breaker_names):
            raise ValueError(f"state has {len(state)} breakers, the feeder has {len(self.grid.breaker_names)}")
        return state

    @property
    def breaker_state(self) -> tuple[int, ...]:
        return self._state

    def mask_cache_info(self):
        """Hits and misses of the feeder masks (a miss: one check per breaker flip)."""
        return self._feeder_mask.cache_info()

    def cache_clear(self) -> None:
        """Forget every power flow and mask (the benchmark's cold start)."""
        self.grid.cache_clear()
        self._feeder_mask.cache_clear()

    # ------------------------------------------------------------------ EnvBase
    def _observe(self, violation: bool) -> TensorDict:
        state = torch.tensor(self._state, dtype=torch.int8)
        masks = self.action_masks()
        # _new_unsafe skips per-leaf checks (as TorchRL's own gym wrapper does): every leaf is built here.
        out = {k: TensorDict._new_unsafe({"observation": self.observer(k, state, self._result), "action_mask": masks[k]},
                                         batch_size=(), device=self.device)
               for k in self.group_names}
        out.update(
            restored_kw=torch.tensor([self._result.restored_kw], dtype=torch.float32),
            restored_weighted=torch.tensor([self._result.restored_weighted], dtype=torch.float32),
            violation=torch.tensor([violation]),
            violation_count=torch.tensor([self._violations]),
            breaker_state=state,
        )
        return TensorDict._new_unsafe(out, batch_size=(), device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDict:
        if self.sampler is not None:
            draw_scenario(self.grid, self.sampler, self.episode_index)
        self.episode_index += self.episode_stride
        self.observer.refresh()
        self._reward_total = self.grid.total_weighted
        self._state = self.grid.post_outage_state
        self._result = self.grid.evaluate(self._state)
        self._t = 0
        self._violations = 0
        out = self._observe(False)
        false = torch.zeros(1, dtype=torch.bool)
        out.update(done=false, terminated=false.clone(), truncated=false.clone())
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDict:
        nxt = self.joint_next_state(tensordict)
        result = self.grid.evaluate(nxt)
        violation = not result.feasible
        if violation:  # roll back: the state and its result stay
            self._violations += 1
            reward = self.penalty
        else:
            level = self._result.restored_weighted if self.config.reward == "gain" else 0.0
            self._state, self._result = nxt, result
            reward = (result.restored_weighted - level) / self._reward_total if self._reward_total > 0 else 0.0
        self._t += 1
        terminated = False  # a violating action is rolled back; the episode goes on
        truncated = self._t >= self.horizon
        out = self._observe(violation)
        out.update(reward=torch.tensor([reward], dtype=torch.float32),
                   done=torch.tensor([terminated or truncated]),
                   terminated=torch.tensor([terminated]),
                   truncated=torch.tensor([truncated]))
        return out

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._rng.manual_seed(int(seed))

    def rand_action(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        """Uniform over each group's valid actions (its ``action_mask``), from the env's seeded generator."""
        if tensordict is None:
            tensordict = TensorDict({}, batch_size=self.batch_size)
        for k in self.group_names:
            mask = tensordict.get((k, "action_mask"), None)
            if mask is None:
                mask = self.action_masks()[k]
            flat = mask.reshape(-1, mask.shape[-1]).to(torch.float32)
            action = torch.multinomial(flat, 1, generator=self._rng).reshape(mask.shape[:-1])
            tensordict.set((k, "action"), action)
        return tensordict
