"""Console and job log: every module logs through ``logging.getLogger(__name__)`` (loggers under
``marl_restore``), so Hydra's job log (``<run dir>/__main__.log``, conf/hydra/job_logging/) holds the run.

The console shows a message as written, a warning or error led by ``warning:`` / ``error:``; the job
log adds the time, logger and level. TorchRL's coloured stdout handler is replaced by these handlers
(from WARNING: its INFO lines are storage set-up notes); MLflow's table-creation notes are dropped.
A job log that cannot be written (disk full, run directory gone read-only) is one warning, not a logging
traceback per record.
"""

from __future__ import annotations

import logging
import os
import sys


class ConsoleFormatter(logging.Formatter):
    """Plain text, no colours: ``message``, or ``warning: message`` from WARNING up."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        return text if record.levelno < logging.WARNING else f"{record.levelname.lower()}: {text}"


class JobLogHandler(logging.FileHandler):
    """The job log (``<run dir>/__main__.log``). The first write that fails with an OSError (ENOSPC, EROFS,
    EFBIG) is one console warning naming the file; the log is then closed and left alone (the console keeps
    every line), where :class:`logging.FileHandler` printed ``--- Logging error ---`` and a traceback for
    every record."""

    failed = False

    def emit(self, record: logging.LogRecord) -> None:
        if not self.failed:
            super().emit(record)

    def handleError(self, record: logging.LogRecord) -> None:
        exc = sys.exc_info()[1]
        if not isinstance(exc, OSError):
            super().handleError(record)
            return
        if not self.failed:
            self.failed = True
            reason = os.strerror(exc.errno) if exc.errno else str(exc)
            print(f"warning: cannot write the job log {self.baseFilename} ({reason})", file=sys.stderr, flush=True)
        stream, self.stream = self.stream, None
        try:
            if stream is not None:
                stream.close()  # the unwritten buffer goes with it (no second error at exit)
        except OSError:
            pass

    def flush(self) -> None:
        if not self.failed:
            super().flush()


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
