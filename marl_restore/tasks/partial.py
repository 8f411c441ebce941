"""task=evaluate's rows as they come: after every scenario, ``scenarios.csv`` and ``results.json``
(``"status": "incomplete"``) hold the rows so far. SIGTERM or SIGINT ends the run with those rows and
one line saying so (:mod:`.stop`: exit 128 + the signal); ``evaluate.resume=RUN_DIR`` (the same run directory
included) keeps them and evaluates the rest, for the same final results as an uninterrupted run."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import os
import signal
from pathlib import Path

from ..config import Config
from ..errors import ConfigError
from ..grid.feeders import sha256
from ..results import write_results
from ..safe_load import UnreadableFile, load_mapping
from .stop import SIGNALS, Stopped


def resume_key(cfg: Config) -> dict:
    """What decides an evaluation's rows: a resumed run must match it in every key."""
    return {"feeder": cfg.feeder.spec, "coupling": cfg.feeder.coupling, "der_rating": cfg.feeder.der_rating,
            "weights": cfg.feeder.weights, "policy": cfg.policy,
            "execution": None if cfg.execution is None else dataclasses.asdict(cfg.execution),
            "scenario": dataclasses.asdict(cfg.scenario),
            "split": cfg.scenarios.split, "seed": cfg.scenarios.seed,
            # the files' contents; None when unset, as results written before these keys read
            **{key: path and sha256(Path(path)) for key, path in (("frozen", cfg.evaluate.frozen),
                                                                 ("plans", cfg.evaluate.plans))}}


class PartialResults:
    """The rows of one evaluation, written after each ``add``; those of ``resume`` kept first."""

    def __init__(self, cfg: Config, out: Path, total: int):
        self.out, self.total, self.key = out, total, resume_key(cfg)
        self.rows: list[dict] = [] if not cfg.evaluate.resume else self._read(Path(cfg.evaluate.resume))
        self.kept = len(self.rows)
        self._writing, self._pending = False, 0

    def _read(self, folder: Path) -> list[dict]:
        path = folder / "results.json"
        try:
            saved = load_mapping(path)
        except (OSError, UnreadableFile) as exc:
            raise ConfigError(f"evaluate.resume: {path} is unreadable ({exc})") from None
        theirs = saved.get("resume_key")
        if not isinstance(theirs, dict) or not isinstance(saved.get("per_scenario"), list):
            raise ConfigError(f"evaluate.resume: {path} is not the results of task=evaluate")
        for key, value in self.key.items():
            if theirs.get(key) != value:
                raise ConfigError(f"evaluate.resume: {path} ran with {key}={theirs.get(key)!r}, this run has {value!r}")
        rows = saved["per_scenario"]
        if len(rows) > self.total or not all(isinstance(r, dict) and isinstance(r.get("scenario"), str) for r in rows):
            raise ConfigError(f"evaluate.resume: {path} holds {len(rows)} rows for {self.total} scenarios")
        return rows

    def done(self, position: int, scenario_name: str) -> bool:
        """Whether the scenario at ``position`` is among the kept rows (their names must agree)."""
        if position >= self.kept:
            return False
        if self.rows[position]["scenario"] != scenario_name:
            raise ConfigError(f"evaluate.resume: row {position} is scenario {self.rows[position]['scenario']}, "
                              f"this run's is {scenario_name}")
        return True

    def add(self, row: dict, header: dict) -> None:
        self.rows.append(row)
        self.write(header)

    def write(self, header: dict) -> None:
        """Both files, a stop signal held until they are whole."""
        self._writing = True
        try:
            write_csv(self.rows, self.out / "scenarios.csv")
            write_results({**header, "resume_key": self.key, "scenarios_done": len(self.rows),
                           "scenarios_total": self.total, "per_scenario": self.rows, "status": "incomplete"}, self.out)
        finally:
            self._writing = False
        if self._pending:
            raise Stopped(self._pending)

    @contextlib.contextmanager
    def stop_on_signals(self):
        """SIGTERM / SIGINT raise :class:`Stopped` at once (the rows so far are on disk); the run ends with
        one line and exit 128 + the signal."""
        def handler(signum, frame):
            if self._writing:
                self._pending = signum
                return
            raise Stopped(signum)

        try:
            previous = {sig: signal.signal(sig, handler) for sig in SIGNALS}
        except ValueError:  # not the main thread: no signals to catch
            previous = {}
        try:
            yield
        except Stopped as stop:
            stop.note = (f"{len(self.rows)} of {self.total} scenarios done, their rows in {self.out / 'results.json'} "
                         f"(status incomplete) and scenarios.csv; evaluate.resume={self.out} continues")
            raise
        finally:
            for sig, old in previous.items():
                signal.signal(sig, old)


def write_csv(rows: list[dict], path: Path) -> Path:
    """One line per scenario: its name, the gap to its optimum in percent and the optimum's status first,
    then the rest; gaps to 0.01 %, other numbers to 0.001. Atomic, so a stop between scenarios never
    leaves a torn csv."""
    renamed = {"gap": "gap_pct", "gap_to_bound": "gap_to_bound_pct"}
    first = ("scenario", "gap", "optimum_status", "gap_to_bound")

    def line(row: dict) -> dict:
        ordered = {k: row[k] for k in first} | {k: v for k, v in row.items() if k not in first}
        return {renamed.get(k, k): round(100 * v, 2) if k in renamed else
                round(v, 3) if isinstance(v, float) else v for k, v in ordered.items()}

    lines = [line(r) for r in rows]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".csv.tmp")
    try:
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(lines[0]))
            writer.writeheader()
            writer.writerows(lines)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
