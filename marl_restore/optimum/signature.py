"""Who wrote an optimum cache entry. Anyone who can write the (shared) cache folder can write an entry,
and an entry for a feasible but worse state, every figure made to agree, passes the evidence checks
(:mod:`.evidence`: they prove the state is what it claims, not that it is the best). So each entry this
code writes carries an HMAC-SHA256 over its canonical JSON (sorted keys, compact, the cache key among
them, the signature field left out), keyed by a secret only those who trust each other hold; an entry is
believed only when its signature verifies under the reader's key, then the evidence checks run as before.

The key is the bytes of a file: ``$MARL_RESTORE_CACHE_KEY`` when set (a team sharing a cache shares one
key file, readable by its group; it must exist), else ``optimum-cache.key`` in the user's own cache home
(``~/.cache/marl_restore/``, or ``$XDG_CACHE_HOME/marl_restore/``; never in ``$MARL_RESTORE_CACHE``, the
folder others may write), made on first use with 32 random bytes, mode 0600. A key file that cannot be
read, is not a regular file, holds fewer than 32 bytes, or that others could replace (group- or
other-writable) or read (other-readable) is a :class:`~marl_restore.errors.ConfigError` naming it: one
``error:`` line, before anything is solved."""

from __future__ import annotations

import errno
import hashlib
import hmac
import json
import os
import secrets
import stat
from pathlib import Path

from ..errors import ConfigError
from ..grid.feeders import default_cache_dir

KEY_ENV = "MARL_RESTORE_CACHE_KEY"
KEY_NAME = "optimum-cache.key"
KEY_BYTES = 32  # what a new key holds, and the least a key file may hold
MAX_KEY_BYTES = 4096  # a key file is a few bytes; anything larger is the wrong file
FIELD = "signature"  # the entry's field that holds it
SCHEME = "hmac-sha256:"


def key_path() -> Path:
    given = os.environ.get(KEY_ENV)
    return Path(given).expanduser() if given else default_cache_dir().parent / KEY_NAME


def _where(path: Path) -> str:
    return f"optimum cache key {path}" + (f" ({KEY_ENV})" if os.environ.get(KEY_ENV) else "")


def cache_secret() -> bytes:
    """The reader's and writer's key (read afresh at each call: a few bytes, next to a power flow)."""
    path, given = key_path(), bool(os.environ.get(KEY_ENV))
    for attempt in range(2):
        try:
            return _read_key(path)
        except FileNotFoundError:
            if given:
                raise ConfigError(f"{_where(path)} does not exist (a team makes one: head -c {KEY_BYTES} "
                                  f"/dev/urandom > {path}; chmod 640 {path}); or unset {KEY_ENV} for your own "
                                  f"key, or set optimum.cache=false") from None
            if attempt:  # made, yet not there: a link to nothing in its place
                raise ConfigError(f"cannot create {_where(path)} (a dangling link is in its place): remove it, "
                                  f"or set {KEY_ENV} to a key file, or optimum.cache=false") from None
        _create_key(path)


def _read_key(path: Path) -> bytes:
    fix = "; or set optimum.cache=false" if os.environ.get(KEY_ENV) else \
        f"; or set {KEY_ENV} to a key file, or optimum.cache=false"
    try:  # non-blocking: a FIFO named as the key must not hang the run
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise ConfigError(f"cannot read {_where(path)} ({exc.strerror or exc}){fix}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(f"{_where(path)} is not a regular file{fix}")
        mode = stat.S_IMODE(info.st_mode)
        if mode & 0o022:
            raise ConfigError(f"{_where(path)} is writable by its group or others (mode {mode:04o}): whoever can "
                              f"replace it can sign cache entries (chmod go-w {path}){fix}")
        if mode & 0o004:
            raise ConfigError(f"{_where(path)} is readable by others (mode {mode:04o}): anyone on the machine could "
                              f"sign cache entries (chmod o-r {path}){fix}")
        data = b""
        while len(data) <= MAX_KEY_BYTES:
            chunk = os.read(fd, MAX_KEY_BYTES + 1 - len(data))
            if not chunk:
                break
            data += chunk
    except OSError as exc:
        raise ConfigError(f"cannot read {_where(path)} ({exc.strerror or exc}){fix}") from None
    finally:
        os.close(fd)
    if not data:
        raise ConfigError(f"{_where(path)} is empty; a key holds at least {KEY_BYTES} random bytes "
                          f"(head -c {KEY_BYTES} /dev/urandom > {path}){fix}")
    if len(data) < KEY_BYTES:
        raise ConfigError(f"{_where(path)} holds {len(data)} bytes; a key holds at least {KEY_BYTES} random bytes "
                          f"(head -c {KEY_BYTES} /dev/urandom > {path}){fix}")
    if len(data) > MAX_KEY_BYTES:
        raise ConfigError(f"{_where(path)} holds over {MAX_KEY_BYTES} bytes: not a key file{fix}")
    return data


def _create_key(path: Path) -> None:
    """32 random bytes at ``path``, mode 0600, whole or not at all: written to a temporary file, then
    hard-linked into place, so a process starting at the same moment (parallel jobs, spawned workers)
    reads either no key or this one; the one that loses the race reads the winner's."""
    tmp = path.parent / f".{path.name}.{secrets.token_hex(8)}.tmp"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(secrets.token_bytes(KEY_BYTES))
            f.flush()
            os.fsync(f.fileno())
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass  # another process made it first: its key is the key
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK):
                raise
            if not path.exists():  # a file system without hard links: a rename, whole as well
                os.rename(tmp, path)
    except OSError as exc:
        raise ConfigError(f"cannot create {_where(path)} ({exc.strerror or exc}): set {KEY_ENV} to a key file, or "
                          f"optimum.cache=false") from None
    finally:
        tmp.unlink(missing_ok=True)


def canonical(entry: dict) -> bytes:
    """The signed bytes: the entry's JSON with sorted keys and no spaces, its signature left out."""
    return json.dumps({k: v for k, v in entry.items() if k != FIELD}, sort_keys=True, separators=(",", ":")).encode()


def sign(entry: dict, secret: bytes) -> str:
    return SCHEME + hmac.new(secret, canonical(entry), hashlib.sha256).hexdigest()


def signature_problem(entry: dict, secret: bytes) -> str | None:
    """Why the entry's signature is not this key's (None: it is)."""
    given = entry.get(FIELD)
    if given is None:
        return f"it is not signed; entries are signed with the key in {key_path()}"
    if not (isinstance(given, str) and given.isascii() and hmac.compare_digest(given, sign(entry, secret))):
        return f"its signature does not verify under the key in {key_path()}: signed with another key, or edited"
    return None
