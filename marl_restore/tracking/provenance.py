"""Where a run comes from: its host, pid and the pid's start time (so a RUNNING run whose process is gone,
SIGKILLed, can be told from a live one), the context tags ``mlflow.start_run`` would set, and when the
job started."""

from __future__ import annotations

import contextlib
import getpass
import os
import socket
import subprocess
import time
from pathlib import Path


def job_started_ms(directory: Path | str) -> int:
    """When the job writing into ``directory`` started, in ms: the time Hydra saved its config there
    (``.hydra/config.yaml``, written before the task runs), else now (library use)."""
    try:
        return int((Path(directory) / ".hydra" / "config.yaml").stat().st_mtime * 1000)
    except OSError:
        return int(time.time() * 1000)


def _proc_start(pid: int) -> str | None:
    """The process's start time in clock ticks since boot (Linux), which a reused pid does not share."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def process_tags() -> dict[str, str]:
    tags = {"host": socket.gethostname(), "pid": str(os.getpid())}
    started = _proc_start(os.getpid())
    return tags | ({"pid_started": started} if started else {})


def process_alive(tags: dict[str, str]) -> bool | None:
    """Whether the process a run's tags name still runs: None when it cannot be told (another host,
    no pid tag)."""
    if tags.get("host") != socket.gethostname() or not tags.get("pid", "").isdigit():
        return None
    pid = int(tags["pid"])
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        pass
    started = tags.get("pid_started")
    return started is None or _proc_start(pid) == started


def source_tags() -> dict[str, str]:
    """The context tags ``mlflow.start_run`` would set (MlflowClient.create_run sets none): user,
    source, and the git commit when the package sits in a git work tree."""
    tags = {"mlflow.source.name": "marl_restore", "mlflow.source.type": "LOCAL"}
    with contextlib.suppress(Exception):
        tags["mlflow.user"] = getpass.getuser()
    root = Path(__file__).resolve().parents[2]
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        top = subprocess.run(["git", "-C", str(root), "rev-parse", "--show-toplevel", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=True).stdout.split()
        if len(top) == 2 and Path(top[0]).resolve() == root:  # not a git tree the package merely sits in
            tags["mlflow.source.git.commit"] = top[1]
    return tags
