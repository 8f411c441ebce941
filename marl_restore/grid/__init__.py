"""Grid layer: feeder data, feeder specs and the OpenDSS restoration model. No torch here."""

from .engine import GridResult, RestorationGrid
from .feeders import FeederError, ensure_feeder, fetch
from .spec import FeederSpec, SpecError, load_spec, parse_spec

__all__ = ["GridResult", "RestorationGrid", "FeederError", "ensure_feeder", "fetch", "FeederSpec",
           "SpecError", "load_spec", "parse_spec"]
