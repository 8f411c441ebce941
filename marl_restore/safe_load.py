"""Every YAML and JSON file a user can hand the project (feeder specs, plans, a run's config.yaml,
results.json, manifest.json, optimum cache entries) is read here, and cannot be bombed: a size limit,
YAML aliases refused (a few KB of nested aliases expand to gigabytes once anything walks the data),
nesting depth bounded, strict UTF-8. Every failure is one :class:`UnreadableFile` naming the file."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

MAX_BYTES = 8 << 20  # no spec, plan or run file of the project comes near this
MAX_DEPTH = 32  # nesting of mappings and lists; the deepest file the project writes has 6


class UnreadableFile(ValueError):
    """A user-supplied file is too large, not UTF-8, not valid YAML/JSON, too deep or uses YAML aliases."""


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader without aliases and with a nesting bound, checked while composing (before any recursion
    or expansion can run away)."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark
            raise UnreadableFile(f"line {mark.line + 1}: YAML aliases (*name) are not accepted")
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise UnreadableFile(f"nested deeper than {MAX_DEPTH} levels")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def read_text(path: Path | str, max_bytes: int = MAX_BYTES) -> str:
    """The file as UTF-8 text, at most ``max_bytes``; OSError passes through (the caller knows whether a
    missing file is an error)."""
    path = Path(path)
    with path.open("rb") as f:
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise UnreadableFile(f"{path}: larger than {max_bytes >> 20} MB")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UnreadableFile(f"{path}: not UTF-8 text (byte {exc.start})") from None


def parse_yaml(text: str, source: str):
    """YAML text (from ``source``, for the message) with the bounds above."""
    try:
        return yaml.load(text, Loader=_BoundedLoader)  # noqa: S506 - a SafeLoader subclass
    except UnreadableFile as exc:
        raise UnreadableFile(f"{source}: {exc}") from None
    except yaml.YAMLError as exc:
        detail = " ".join(str(exc).replace('in "<unicode string>", ', "").split())
        raise UnreadableFile(f"{source}: not valid YAML ({detail})") from None
    except (RecursionError, MemoryError):
        raise UnreadableFile(f"{source}: nested too deeply or too large to read") from None


def parse_json(text: str, source: str):
    """JSON text with the depth bound (the parser's own recursion limit stops a deeper file first)."""
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise UnreadableFile(f"{source}: not valid JSON ({exc})") from None
    except (RecursionError, MemoryError):
        raise UnreadableFile(f"{source}: nested too deeply or too large to read") from None
    if _depth(data) > MAX_DEPTH:
        raise UnreadableFile(f"{source}: nested deeper than {MAX_DEPTH} levels")
    return data


def load_yaml(path: Path | str, max_bytes: int = MAX_BYTES):
    return parse_yaml(read_text(path, max_bytes), str(path))


def load_json(path: Path | str, max_bytes: int = MAX_BYTES):
    return parse_json(read_text(path, max_bytes), str(path))


def _depth(data) -> int:
    """Nesting of lists and mappings, without recursion."""
    deepest, stack = 0, [(data, 1)]
    while stack:
        value, level = stack.pop()
        if isinstance(value, (dict, list)):
            deepest = max(deepest, level)
            stack.extend((v, level + 1) for v in (value.values() if isinstance(value, dict) else value))
    return deepest


def load_mapping(path: Path | str, max_bytes: int = MAX_BYTES) -> dict:
    """A YAML (or JSON) file that must hold a mapping: a run's config.yaml, results.json, manifest.json."""
    data = load_yaml(path, max_bytes) if Path(path).suffix in (".yaml", ".yml") else load_json(path, max_bytes)
    if not isinstance(data, dict):
        raise UnreadableFile(f"{path}: expected a mapping, got {type(data).__name__}")
    return data
