"""Entry point: ``python -m marl_restore task=... feeder=... +experiment=...``."""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from .errors import UserError


@hydra.main(version_base="1.3", config_path="pkg://marl_restore.conf", config_name="config")
def _hydra_main(cfg: DictConfig) -> float | None:
    from .tasks import objective, run_task

    try:
        return objective(cfg, run_task(cfg))  # a sweeper's value (Optuna); Hydra ignores it otherwise
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)


def main() -> None:
    _hydra_main()


if __name__ == "__main__":
    main()
