"""Entry point: ``python -m marl_restore task=... feeder=... +experiment=...``."""

import sys

import hydra
from omegaconf import DictConfig

from .errors import UserError


@hydra.main(version_base="1.3", config_path="pkg://marl_restore.conf", config_name="config")
def _hydra_main(cfg: DictConfig) -> None:
    from .tasks import run_task

    try:
        run_task(cfg)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)


def main() -> None:
    _hydra_main()


if __name__ == "__main__":
    main()
