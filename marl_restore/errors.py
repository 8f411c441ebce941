"""User-facing errors: bad input gets one line naming the file, key or value, and exit code 2."""

import errno

from .grid.feeders import FeederError
from .grid.spec import SpecError
from .safe_load import UnreadableFile


class ConfigError(ValueError):
    """A config key has a value the project cannot use."""


class OutputError(ValueError):
    """A run directory or output file the project cannot write (disk full, read-only, not a folder)."""


# errno of an OSError that is the user's disk or folder, not a bug
OUTPUT_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG, errno.ENOTDIR)


def output_error(exc: OSError, path=None) -> OutputError:
    return OutputError(f"cannot write {path or exc.filename or 'the run directory'} ({exc.strerror or exc})")


UserError = (SpecError, FeederError, ConfigError, UnreadableFile, OutputError)
