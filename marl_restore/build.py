"""Objects built from the Hydra config, shared by every task."""

from __future__ import annotations

import functools

from omegaconf import DictConfig, OmegaConf

from .errors import ConfigError
from .grid import RestorationGrid
from .grid.spec import WEIGHT_MODES


def make_grid(cfg: DictConfig, **overrides) -> RestorationGrid:
    """The grid of ``cfg.feeder``; ``overrides``: other ``RestorationGrid`` keywords (the benchmark's)."""
    if cfg.feeder.weights not in WEIGHT_MODES:
        raise ConfigError(f"feeder.weights: '{cfg.feeder.weights}' is not one of {list(WEIGHT_MODES)}")
    kwargs = {"feeders_root": cfg.feeders.root, "verify_feeders": cfg.feeders.verify,
              "coupling": cfg.feeder.coupling, "der_rating": cfg.feeder.der_rating, "cache_size": cfg.feeder.cache_size,
              "weights": cfg.feeder.weights}
    return RestorationGrid(cfg.feeder.spec, **{**kwargs, **overrides})


ENV_KEYS = ("horizon", "masked", "single_agent", "noop", "penalty", "end_on_violation", "mask_check")


def _env_kwargs(env_cfg: dict) -> dict:
    unknown = sorted(set(env_cfg) - set(ENV_KEYS))
    if unknown:
        raise ConfigError(f"env.{unknown[0]}: unknown key (known: {', '.join(ENV_KEYS)})")
    return dict(env_cfg)


def _env_from_config(cfg: dict):
    """Top-level (hence picklable) builder used by :func:`env_factory`."""
    from .env import RestorationEnv

    return RestorationEnv(make_grid(OmegaConf.create(cfg)), **_env_kwargs(cfg["env"]))


def env_factory(cfg: DictConfig):
    """A picklable no-argument callable that builds the env: for SerialEnv, ParallelEnv and collectors."""
    plain = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in ("feeder", "feeders", "env")}
    return functools.partial(_env_from_config, plain)


def make_env(cfg: DictConfig, grid: RestorationGrid | None = None):
    """The restoration env of ``cfg.feeder`` / ``cfg.feeders`` / ``cfg.env``, with its own OpenDSS engine
    (or on ``grid``, one built with other options)."""
    if grid is None:
        return env_factory(cfg)()
    from .env import RestorationEnv

    return RestorationEnv(grid, **_env_kwargs(OmegaConf.to_container(cfg.env, resolve=True)))
