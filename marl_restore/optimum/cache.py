"""The optimum cache: one JSON entry per case, keyed on everything that decides the answer, signed with
the user's (or team's) key (:mod:`.signature`), written atomically; an unreadable, foreign or unsigned
entry, or one signed with another key, is solved again, never a crash."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import secrets
import sys
from importlib.metadata import version
from pathlib import Path

from ..grid import RestorationGrid
from ..grid.feeders import default_cache_dir, file_digests, manifest_files
from ..safe_load import UnreadableFile, load_json
from .signature import FIELD, cache_secret, sign, signature_problem

# Part of the cache key. Bump it whenever a change to the engine (grid/), the MILP (optimum/milp/) or
# the enumeration can change the optimum of a case: older cache entries are then unused.
OPTIMUM_MODEL_VERSION = 8  # 8: an answer the rows cut off is `bounded` (rows_consistent); ties to the watt
# Their versions are part of the cache key too: this package, the power flow, the MILP solver.
KEY_DISTRIBUTIONS = ("marl_restore", "opendssdirect.py", "dss-python", "highspy")
SOLVER_DISTRIBUTIONS = {"scip": "pyscipopt"}  # a solver's own package, in the key of its results only
# A cache entry without these is foreign or damaged, and is solved again.
ENTRY_KEYS = ("cache_key", "method", "status", "feasible", "optimum_weighted", "optimum_kw", "optimum_rated_kw",
              "optimum_state", "upper_bound_weighted", "seconds")


def optimum_cache_dir() -> Path:
    return Path(os.environ.get("MARL_RESTORE_CACHE", default_cache_dir().parent)) / "optimum"


def feeder_file_digests(grid: RestorationGrid) -> dict[str, str | None]:
    """SHA-256 of the files OpenDSS reads for this case, as they are on disk: every manifest file of the
    feeder folder (the case-fix copies included), the master and the bus coordinates."""
    spec = grid.spec
    return file_digests(grid.feeder_root, [*manifest_files(spec.feeder_dir), spec.master, *filter(None, [spec.bus_coords])])


def cache_key(grid: RestorationGrid, method: str, options: dict) -> str:
    """SHA-256 over the parsed spec (coupling and limits included, not the path it came from), the active
    scenario, the feeder files on disk, the method and its options, and the code versions."""
    spec = dataclasses.asdict(grid.spec)
    del spec["source"]
    options, versions = dict(options), KEY_DISTRIBUTIONS
    if options.get("solver") == "highs":  # the HiGHS loop's keys as before the solver option
        del options["solver"]
    elif "solver" in options:
        versions = (*versions, SOLVER_DISTRIBUTIONS[options["solver"]])
    inputs = {"spec": spec, "scenario": grid.scenario.key, "feeder_files": feeder_file_digests(grid), "method": method,
              "options": options,
              "model_version": OPTIMUM_MODEL_VERSION, "versions": {d: version(d) for d in versions}}
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()


def entry_path(grid: RestorationGrid, method: str, key: str) -> Path:
    return optimum_cache_dir() / f"{grid.spec.name}-{grid.spec.coupling}-{grid.scenario.name}-{method}-{key}.json"


def read_entry(path: Path, key: str, secret: bytes | None = None) -> dict | None:
    """The cached summary at ``path`` as written, its signature taken off; None when there is none, or it is
    unreadable, not this key's, or not signed with ``secret`` (default: :func:`.signature.cache_secret`)."""
    try:
        entry = load_json(path)
    except FileNotFoundError:
        return None
    except (OSError, UnreadableFile):  # truncated, garbage, too large or too deep
        entry = None
    if not (isinstance(entry, dict) and entry.get("cache_key") == key and set(ENTRY_KEYS) <= entry.keys()):
        print(f"marl_restore: optimum cache entry {path} is unreadable or foreign; solving again", file=sys.stderr)
        return None
    problem = signature_problem(entry, cache_secret() if secret is None else secret)
    if problem:
        print(f"marl_restore: optimum cache entry {path} is not believed ({problem}); solving again", file=sys.stderr)
        return None
    return {k: v for k, v in entry.items() if k != FIELD}


def write_entry(path: Path, summary: dict, secret: bytes | None = None) -> None:
    """Signed with ``secret`` (default: :func:`.signature.cache_secret`) over the JSON as a reader will load
    it. Atomic: a temporary file in the same folder, then os.replace. Parallel writers of one key each
    replace the whole file, so a reader sees one complete entry (or none). The file's mode follows the
    user's umask (a shared cache is readable by those it is shared with), unlike mkstemp's 0600."""
    entry = json.loads(json.dumps(plain(summary)))  # what a reader gets back (lists, string keys)
    entry[FIELD] = sign(entry, cache_secret() if secret is None else secret)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{secrets.token_hex(8)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(entry, f, indent=2)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def plain(value):
    """JSON-safe copy (numpy scalars from the solvers become floats)."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set)):
        return [plain(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        return value.item()
    return value
