"""Objects built from the typed config (:class:`marl_restore.config.Config`), shared by every task."""

from __future__ import annotations

import functools

from .config import Config, EnvConfig, FeederConfig, FeedersConfig
from .grid import RestorationGrid


def make_grid(cfg: Config, **overrides) -> RestorationGrid:
    """The grid of ``cfg.feeder``; ``overrides``: other ``RestorationGrid`` keywords (the benchmark's)."""
    return _grid(cfg.feeder, cfg.feeders, **overrides)


def _grid(feeder: FeederConfig, feeders: FeedersConfig, **overrides) -> RestorationGrid:
    kwargs = {"feeders_root": feeders.root, "verify_feeders": feeders.verify, "coupling": feeder.coupling,
              "der_rating": feeder.der_rating, "weights": feeder.weights, "cache_size": feeder.cache_size}
    return RestorationGrid(feeder.spec, **{**kwargs, **overrides})


def _env(feeder: FeederConfig, feeders: FeedersConfig, env: EnvConfig):
    """Top-level (hence picklable) builder used by :func:`env_factory`."""
    from .env import RestorationEnv

    return RestorationEnv(_grid(feeder, feeders), env)


def env_factory(cfg: Config):
    """A picklable no-argument callable that builds the env: for SerialEnv, ParallelEnv and collectors."""
    return functools.partial(_env, cfg.feeder, cfg.feeders, cfg.env)


def make_env(cfg: Config, grid: RestorationGrid | None = None):
    """The restoration env of ``cfg.feeder`` / ``cfg.feeders`` / ``cfg.env``, with its own OpenDSS engine
    (or on ``grid``, one built with other options)."""
    if grid is None:
        return env_factory(cfg)()
    from .env import RestorationEnv

    return RestorationEnv(grid, cfg.env)
