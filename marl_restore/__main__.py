"""Entry point: ``python -m marl_restore task=... feeder=... +experiment=...``."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from . import conf as _schema  # noqa: F401  registers the schema conf/config.yaml names (a sweep's snapshot too)
from .errors import UserError

RUN_DIR_ROOM = 64 << 10  # bytes written (and dropped) before Hydra: room for its .hydra files and the job log
HYDRA_FLAGS = ("-m", "--multirun", "--help", "-h", "--hydra-help", "--cfg", "-c", "--info", "-i", "--shell-completion",
               "-sc", "--config-path", "-cp", "--config-name", "-cn", "--config-dir", "-cd", "--version", "--resolve")


def fail(exc: BaseException | str) -> None:
    print(f"error: {exc}", file=sys.stderr)
    sys.exit(2)


@hydra.main(version_base="1.3", config_path="pkg://marl_restore.conf", config_name="config")
def _hydra_main(cfg: DictConfig) -> float | None:
    from .tasks import objective, run_task

    try:
        return objective(cfg, run_task(cfg))  # a sweeper's value (Optuna); Hydra ignores it otherwise
    except Exception as exc:
        if HydraConfig.get().mode != RunMode.MULTIRUN:
            if isinstance(exc, UserError):
                fail(exc)
            raise
        from .sweeps import record_failure  # a failed job is recorded and the sweep goes on

        print(f"error: {record_failure(exc, isinstance(exc, UserError))}", file=sys.stderr)
        return None


def check_run_dir(args: list[str]) -> None:
    """The run directory (``hydra.run.dir``, else ``outputs/`` in the working directory) can be written,
    or one line before Hydra, which would fail with a traceback."""
    given = [a.split("=", 1)[1] for a in args if a.startswith("hydra.run.dir=")]
    target = Path(given[-1] if given else "outputs").absolute()
    existing = next(p for p in (target, *target.parents) if p.exists())
    if not existing.is_dir():
        fail(f"hydra.run.dir: cannot write {target} ({existing} is not a folder)")
    if not os.access(existing, os.W_OK | os.X_OK):
        fail(f"hydra.run.dir: cannot write {target} ({existing} is read-only)")
    try:  # a full disk (or quota, or file size limit): Hydra's own first write would fail with a traceback
        with tempfile.TemporaryFile(dir=existing) as probe:  # unnamed on Linux: nothing left behind
            probe.write(bytes(RUN_DIR_ROOM))
            probe.flush()
    except OSError as exc:
        fail(f"hydra.run.dir: cannot write {target} ({exc.strerror or exc})")


def main() -> None:
    args = sys.argv[1:]
    if not any(a in HYDRA_FLAGS or a.split("=")[0] in HYDRA_FLAGS for a in args):
        from .config import compose

        try:  # a bad key or value is one line, before Hydra sets anything up
            compose(args)
        except UserError as exc:
            fail(exc)
        check_run_dir(args)
    _hydra_main()
    from .sweeps import failure_line

    failed = failure_line()  # a multirun whose jobs failed ends non-zero, naming them
    if failed:
        print(f"error: {failed[0]}", file=sys.stderr)
        sys.exit(failed[1])


if __name__ == "__main__":
    main()
