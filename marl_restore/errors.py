"""User-facing errors: bad input gets one line naming the file, key or value, and exit code 2."""

from .grid.feeders import FeederError
from .grid.spec import SpecError
from .safe_load import UnreadableFile


class ConfigError(ValueError):
    """A config key has a value the project cannot use."""


UserError = (SpecError, FeederError, ConfigError, UnreadableFile)
