"""The schema's rules that read several keys or a reference's form: the checks a composed config must
pass before any work (:func:`validate`, run by :func:`marl_restore.config.compose`)."""

from __future__ import annotations

import dataclasses
import math
import re
from typing import TYPE_CHECKING, Any

from .errors import ConfigError

if TYPE_CHECKING:
    from .config import EnvConfig, ExecutionConfig


# MLflow references a user may give (policy=, train.resume=): an id, no path parts (runs:/ID/../.. reaches any folder)
REFERENCES = {"runs:/": (re.compile(r"[0-9a-f]{32}"), "RUN_ID: 32 hex digits"),
              "models:/": (re.compile(r"m-[0-9a-f]{32}"), "MODEL_ID: m-<32 hex>")}


def island_problem(env: EnvConfig, execution: ExecutionConfig) -> str | None:
    """Why ``env.communication=island`` cannot run with these settings (None: it can). Its execution is the
    island's bidding, so the turn-taking recipe's keys stay at the joint recipe's values."""
    if env.observation != "local":
        return f"env.communication: island messages extend the local observation (env.observation=local, got {env.observation})"
    if env.single_agent:
        return "env.communication: island coordinates several agents, not env.single_agent=true"
    if not env.masked or env.mask_check != "budget":
        return ("env.communication: the island's bids are screened by its budget, as training's masks must be "
                f"(env.masked=true, env.mask_check=budget; got masked={env.masked}, mask_check={env.mask_check})")
    for key, off in (("turns", False), ("fill", "none"), ("phase_screen", False)):
        if getattr(execution, key) not in (None, off):
            return f"execution.{key}: {getattr(execution, key)} is not used with env.communication=island (the island's bids decide who acts)"
    return None


def reference_problem(source: str) -> str | None:
    """Why ``source`` is not a valid ``runs:/ID`` or ``models:/ID`` reference; None when it is, or is none."""
    for prefix, (pattern, what) in REFERENCES.items():
        if source.startswith(prefix) and not pattern.fullmatch(source.removeprefix(prefix).removesuffix("/")):
            return f"'{source}' is not {prefix}{what}, nothing after it"
    return None


def validate(node: Any, path: str = "") -> None:
    """Ranges and choices of every field, recursively; a ConfigError naming the first bad key."""
    for f in dataclasses.fields(node):
        value, key = getattr(node, f.name), f"{path}{f.name}"
        if dataclasses.is_dataclass(value):
            validate(value, key + ".")
            continue
        meta = f.metadata
        if "choices" in meta:
            if not (value is None and meta["optional"]) and value not in meta["choices"]:
                raise ConfigError(f"{key}: '{value}' is not one of {list(meta['choices'])}")
            continue
        bounds = (("gt", lambda v, b: v > b, ">"), ("ge", lambda v, b: v >= b, ">="),
                  ("lt", lambda v, b: v < b, "<"), ("le", lambda v, b: v <= b, "<="))
        for name, ok, sign in bounds:
            if name in meta and not (math.isfinite(value) and ok(value, meta[name])):
                raise ConfigError(f"{key}: must be {sign} {meta[name]}, got {value!r}")
    problem = node.check() if hasattr(node, "check") else None
    if problem:
        raise ConfigError(f"{path}{problem}")
