"""Objects built from the Hydra config, shared by every task."""

from __future__ import annotations

from omegaconf import DictConfig

from .grid import RestorationGrid


def make_grid(cfg: DictConfig) -> RestorationGrid:
    return RestorationGrid(
        cfg.feeder.spec,
        feeders_root=cfg.feeders.root,
        verify_feeders=cfg.feeders.verify,
        coupling=cfg.feeder.coupling,
        cache_size=cfg.feeder.cache_size,
    )
