"""Resumable training checkpoints: everything that decides the rest of a run, written atomically and
read back without running code.

A checkpoint is a folder ``<run dir>/checkpoints/episode_NNNNNNN/`` holding ``state.pt`` (agents' Q and
target networks, optimizers, target updaters, replay buffers; the selector's generator and epsilon;
the env's episode index and generator; with worker processes each worker's selector generator and,
with ``collector.overlap``, the weights of the batch in flight; torch, numpy and python RNG states;
the run's history, counters and best-checked policy), ``config.yaml`` (the resolved config it trained
with) and, written last, ``manifest.json`` (format, episode, the case's fingerprint, the MLflow run,
the SHA-256 of the other files). It is written into a temporary folder and renamed into place; the
two newest complete checkpoints are kept, so a kill while writing leaves the previous one whole.

``state.pt`` holds only tensors, numbers, strings and containers of them and loads with
``torch.load(weights_only=True)``: a tampered or foreign file is refused, never unpickled.

``train.resume=RUN_DIR`` (or ``runs:/RUN_ID``, found through the run's ``run_dir`` tag or its uploaded
``checkpoints/`` artifacts) continues from the newest checkpoint that verifies; a torn or corrupt
newer one is skipped with a warning naming it. A resumed run keeps the checkpoint's config: a
command-line key that decides the run and differs from it is refused.
"""

from __future__ import annotations

import atexit
import dataclasses
import errno
import hashlib
import json
import logging
import os
import random
import shutil
import tempfile
from pathlib import Path


from ..config import RUN_ONLY, Config, compose, matches, merged, other_tasks_keys
from ..errors import ConfigError, output_error
from ..safe_load import UnreadableFile, load_mapping

log = logging.getLogger(__name__)

FORMAT = 1
KEEP = 2  # complete checkpoints kept: the newest and the one before it
PREFIX = "episode_"
# keys a resumed run may take from the command line: where things are and how they are shown, and other tasks' keys
FREE = RUN_ONLY + tuple(k + suffix for k in other_tasks_keys("train") for suffix in ("", "."))


class CheckpointError(ConfigError):
    """A checkpoint that cannot be used: missing, torn, tampered, or from another case or config."""


# ------------------------------------------------------------------ files

def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write(directory: Path, episode: int, state: dict, config_yaml: str, meta: dict) -> Path:
    """A complete checkpoint of ``episode`` in ``directory`` (a temporary folder, then one rename); older
    ones beyond :data:`KEEP` and temporary folders of torn writes are removed afterwards."""
    import torch

    directory.mkdir(parents=True, exist_ok=True)
    final = directory / f"{PREFIX}{episode:07d}"
    if final.is_dir() and _problem(final) is None:  # already written for this episode (the run's end after a periodic one)
        return final
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=directory))
    try:
        torch.save(state, tmp / "state.pt")
        (tmp / "config.yaml").write_text(config_yaml)
        files = {name: _sha256(tmp / name) for name in ("state.pt", "config.yaml")}
        (tmp / "manifest.json").write_text(json.dumps({"format": FORMAT, "episode": episode, **meta, "files": files},
                                                      indent=1))
        for name in (*files, "manifest.json"):
            _fsync(tmp / name)
        if final.exists():  # a torn or corrupt earlier write of this episode
            shutil.rmtree(final)
        os.rename(tmp, final)
        _fsync(directory)
    except BaseException as exc:  # disk full, a stop signal: no torn folder left behind
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError):
            raise output_error(exc, final) from None
        if isinstance(exc, RuntimeError) and "inline_container" in str(exc):  # torch.save's failed write
            raise output_error(OSError(errno.ENOSPC, "the checkpoint could not be written: disk full?"), final) from None
        raise
    for old in [p for p in checkpoints(directory) if p != final][KEEP - 1:]:
        shutil.rmtree(old, ignore_errors=True)
    for torn in directory.glob(".tmp-*"):
        if torn != tmp:
            shutil.rmtree(torn, ignore_errors=True)
    return final


def checkpoints(directory: Path) -> list[Path]:
    """Checkpoint folders, newest first."""
    return sorted((p for p in directory.glob(f"{PREFIX}*") if p.is_dir()), reverse=True)


def _manifest(path: Path) -> dict:
    try:
        manifest = load_mapping(path / "manifest.json")
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no manifest.json (a torn write)") from None
    except OSError as exc:
        raise CheckpointError(f"{path / 'manifest.json'}: unreadable ({type(exc).__name__})") from None
    except UnreadableFile as exc:
        raise CheckpointError(str(exc)) from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT or not isinstance(manifest.get("files"), dict):
        raise CheckpointError(f"{path / 'manifest.json'}: not a checkpoint manifest of format {FORMAT}")
    return manifest


def _problem(path: Path) -> str | None:
    """Why the checkpoint at ``path`` cannot be used, or None."""
    try:
        manifest = _manifest(path)
        for name, digest in manifest["files"].items():
            file = path / name
            if not file.is_file():
                return f"{file} is missing"
            if _sha256(file) != digest:
                return f"{file} does not match its checksum (torn or modified)"
    except CheckpointError as exc:
        return str(exc)
    return None


def find(directory: Path, key: str = "train.resume") -> tuple[Path, dict]:
    """The newest checkpoint in ``directory`` (a run directory or its checkpoints/ folder, or one
    checkpoint) that verifies, and its manifest; newer ones that do not are named in a warning."""
    directory = Path(directory)
    if (directory / "manifest.json").exists() or directory.name.startswith(PREFIX):
        candidates = [directory]
    else:
        folder = directory / "checkpoints" if (directory / "checkpoints").is_dir() else directory
        if not folder.is_dir():
            raise CheckpointError(f"{key}: {directory} is not a run directory (no checkpoints/)")
        candidates = checkpoints(folder)
        if not candidates:
            old = " (written by an older version, which cannot be resumed)" if (folder / "trainer.pt").exists() else ""
            raise CheckpointError(f"{key}: no checkpoint in {folder}{old}")
    problems = []
    for path in candidates:
        problem = _problem(path)
        if problem is None:
            manifest = _manifest(path)
            if problems:
                log.warning("warning: %s; resuming from the previous checkpoint %s (episode %d)", "; ".join(problems),
                            path, manifest["episode"])
            return path, manifest
        problems.append(problem)
    raise CheckpointError(f"{key}: no usable checkpoint in {directory} ({'; '.join(problems)})")


def load_state(path: Path) -> dict:
    """``state.pt`` with ``weights_only=True``: tensors and plain containers only, never code."""
    import torch

    try:
        return torch.load(path / "state.pt", weights_only=True)
    except Exception as exc:
        first = (str(exc).strip().splitlines() or [""])[0][:160]
        raise CheckpointError(f"train.resume: {path / 'state.pt'} is refused, it is not a checkpoint this code "
                              f"wrote ({type(exc).__name__}: {first})") from None


# ------------------------------------------------------------------ which checkpoint, which config

def locate(source: str, uri: str) -> Path:
    """A local folder holding the run's checkpoints: ``source`` itself, or for ``runs:/RUN_ID`` the run's
    ``run_dir`` tag when it is on this machine, else its ``checkpoints`` artifacts downloaded."""
    from ..tracking.runs import reference_id

    ref = reference_id(source, "train.resume")
    if ref is None:
        return Path(source)
    if ref[0] != "runs":
        raise CheckpointError(f"train.resume: a run directory or runs:/RUN_ID, not {source}")
    from mlflow.artifacts import download_artifacts
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    run_id = ref[1]
    try:
        run = MlflowClient(tracking_uri=uri).get_run(run_id)
    except MlflowException as exc:
        raise CheckpointError(f"train.resume: no run '{run_id}' in {uri} ({str(exc).splitlines()[0][:160]})") from None
    local = run.data.tags.get("run_dir")
    if local and (Path(local) / "checkpoints").is_dir():
        return Path(local)
    target = Path(tempfile.mkdtemp(prefix="marl_restore_resume_"))
    atexit.register(shutil.rmtree, target, ignore_errors=True)  # read at start-up; the run checkpoints anew
    try:
        download_artifacts(run_id=run_id, artifact_path="checkpoints", dst_path=str(target), tracking_uri=uri)
    except (MlflowException, OSError):
        shutil.rmtree(target, ignore_errors=True)
        raise CheckpointError(f"train.resume: run {run_id}'s checkpoints are neither in {local or 'its run directory'} "
                              f"on this machine nor uploaded to {uri} (tracking.log_checkpoints=true uploads "
                              f"them)") from None
    return target


def _flat(data, prefix: str = "") -> dict:
    out = {}
    for k, v in data.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _free(key: str) -> bool:
    return matches(key, FREE)


def resume_config(cfg: Config) -> tuple[Config, Path, dict]:
    """The config a resumed run continues with, the checkpoint and its manifest. The checkpoint's config,
    with the command line's values of the keys in :data:`FREE` where they differ from today's defaults;
    any other key that differs from both is refused, naming it. ``train.resume`` becomes the checkpoint."""
    from ..tracking.store import tracking_uri

    folder = locate(cfg.train.resume, tracking_uri(cfg))
    path, manifest = find(folder)
    try:
        saved = load_mapping(path / "config.yaml")
    except (OSError, UnreadableFile) as exc:
        raise CheckpointError(f"train.resume: {path / 'config.yaml'} is unreadable ({str(exc).splitlines()[0]})") from None
    defaults = dataclasses.asdict(compose())
    ours = _flat(dataclasses.asdict(cfg))
    trained = dataclasses.asdict(merged(Config, f"{path / 'config.yaml'}: ", defaults, saved))
    theirs = _flat(trained)
    base = _flat(defaults)
    given = {k: v for k, v in ours.items() if v != base.get(k)}
    for key, value in given.items():
        if not _free(key) and value != theirs.get(key):
            raise CheckpointError(f"train.resume: {key}={value} differs from the checkpoint's {key}={theirs.get(key)} "
                                  f"({path}); a resumed run keeps the config it trained with")
    layers = {k: v for k, v in given.items() if _free(k)} | {"train.resume": str(path.resolve())}
    nested: dict = {}
    for key, value in layers.items():
        node = nested
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    resumed = merged(Config, "", trained, nested)
    return resumed, path, manifest


# ------------------------------------------------------------------ states as plain tensors

def rng_state() -> dict:
    import numpy as np
    import torch

    name, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss = random.getstate()
    return {"torch": torch.get_rng_state(),
            "numpy": {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                      "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
            "python": {"version": version, "internal": list(internal), "gauss": gauss}}


def set_rng_state(state: dict) -> None:
    import numpy as np
    import torch

    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["internal"]), p["gauss"]))
