"""Console and job log: every module logs through ``logging.getLogger(__name__)`` (loggers under
``marl_restore``), so Hydra's job log (``<run dir>/__main__.log``, conf/hydra/job_logging/) holds the run.

The console shows a message as written, a warning or error led by ``warning:`` / ``error:``; the job
log adds the time, logger and level. TorchRL's coloured stdout handler is replaced by these handlers
(from WARNING: its INFO lines are storage set-up notes); MLflow's table-creation notes are dropped.
"""

from __future__ import annotations

import logging


class ConsoleFormatter(logging.Formatter):
    """Plain text, no colours: ``message``, or ``warning: message`` from WARNING up."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        return text if record.levelno < logging.WARNING else f"{record.levelname.lower()}: {text}"


def adopt_torchrl() -> None:
    """TorchRL's records through the root handlers, WARNING and up (its import installs its own handler)."""
    import torchrl  # noqa: F401

    logger = logging.getLogger("torchrl")
    for handler in list(logger.handlers):
        logger.removeHandler(handler)
    logger.propagate = True
    logger.setLevel(logging.WARNING)


def quiet_mlflow() -> None:
    """No "Creating initial MLflow database tables" notes on a fresh sqlite store, and none of the
    tracebacks MLflow logs for a database error it then raises (the tracker reports it in one line)."""
    logging.getLogger("alembic").setLevel(logging.WARNING)
    logging.getLogger("mlflow.store.db.utils").setLevel(logging.CRITICAL)
