"""``task=check``: switching plans a user supplies, checked as an operator would before executing one.

    python -m marl_restore task=check feeder=ieee123 plan=PATH

PATH is a JSON file holding a list of breaker states, each a list of 0/1 in the spec's breaker order
or a list of closed breaker names. Every state is solved fresh in OpenDSS on one engine build; per
state: ``feasible``, the named ``violations`` (limit, element / DER / phase, value, limit value),
``restored_weighted``, ``restored_rated_kw``, ``restored_kw`` and ``losses_kw``.
"""

from __future__ import annotations

import logging
from pathlib import Path

from ..config import Config
from ..errors import ConfigError
from ..grid import RestorationGrid
from ..safe_load import MAX_BYTES, UnreadableFile, load_json

log = logging.getLogger(__name__)

MAX_PLAN_STATES = 10_000  # each is one fresh power flow; more is a batch job, not a check


def read_plan(path: str | None, breakers: list[str]) -> list[tuple[int, ...]]:
    """The plan's states as 0/1 tuples; a ConfigError naming the file and the entry otherwise."""
    if not path:
        raise ConfigError("plan: give a JSON file of breaker states, e.g. plan=plan.json")
    return parse_states(load_user_json(path, "plan"), breakers, str(Path(path)))


def load_user_json(path: str, key: str, max_bytes: int = MAX_BYTES):
    """The JSON file a user gave as config ``key``; a ConfigError naming it when it cannot be read."""
    file = Path(path)
    try:
        return load_json(file, max_bytes)
    except OSError as exc:
        raise ConfigError(f"{key}: cannot read {file} ({exc.strerror or exc})") from None
    except UnreadableFile as exc:
        raise ConfigError(f"{key}: {exc}") from None


def parse_states(data, breakers: list[str], where: str, empty: bool = False) -> list[tuple[int, ...]]:
    """A plan's states (``data``: a list of 0/1 lists or of closed breaker names) as 0/1 tuples, at most
    ``MAX_PLAN_STATES``; ``empty``: an empty list is a plan too. A ConfigError led by ``where`` otherwise."""
    if not isinstance(data, list) or not (data or empty):
        raise ConfigError(f"{where}: expected a {'' if empty else 'non-empty '}list of breaker states")
    if len(data) > MAX_PLAN_STATES:
        raise ConfigError(f"{where}: {len(data)} states; a plan holds at most {MAX_PLAN_STATES} (split it)")
    index = {b: i for i, b in enumerate(breakers)}
    states = []
    for k, entry in enumerate(data):
        at = f"{where}: state [{k}]"
        if not isinstance(entry, list):
            raise ConfigError(f"{at}: expected a list of 0/1 or of closed breaker names, got {type(entry).__name__}")
        if all(isinstance(x, str) for x in entry):
            unknown = [x for x in entry if x.lower() not in index]
            if unknown:
                raise ConfigError(f"{at}: unknown breaker '{unknown[0]}' (the case has {len(breakers)}, "
                                  f"e.g. {', '.join(breakers[:3])})")
            closed = {index[x.lower()] for x in entry}
            states.append(tuple(int(i in closed) for i in range(len(breakers))))
        elif all(x in (0, 1) and not isinstance(x, float) for x in entry):
            if len(entry) != len(breakers):
                raise ConfigError(f"{at}: {len(entry)} entries, the case has {len(breakers)} breakers")
            states.append(tuple(int(x) for x in entry))
        else:
            raise ConfigError(f"{at}: mixes names and numbers, or holds a value other than 0/1")
    return states


def check_task(cfg: Config) -> dict:
    grid = RestorationGrid.from_config(cfg)
    states = read_plan(cfg.plan, grid.breaker_names)
    rows = []
    for k, state in enumerate(states):
        result = grid.evaluate_fresh(state)
        violations = [] if result.feasible else grid.explain(state)
        rows.append({"index": k, "closed_breakers": [b for b, s in zip(grid.breaker_names, state) if s],
                     "state": list(state), "feasible": result.feasible, "violations": violations,
                     "restored_weighted": result.restored_weighted, "restored_rated_kw": result.restored_rated_kw,
                     "restored_kw": result.restored_kw, "losses_kw": result.losses_kw})
        kinds = sorted({v["limit"] for v in violations})
        log.info(f"state {k}: {'feasible' if result.feasible else 'INFEASIBLE (' + ', '.join(kinds) + ')'}, "
                 f"restored {result.restored_weighted:.1f} weighted, {result.restored_rated_kw:.1f} kW rated")
    return {"task": "check", "feeder": grid.spec.name, "coupling": grid.spec.coupling,
            "der_rating": grid.spec.limits.der_rating, "plan": str(cfg.plan), "breakers": grid.breaker_names,
            "states": rows, "feasible": sum(r["feasible"] for r in rows), "status": "complete"}
