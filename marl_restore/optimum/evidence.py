"""A cache entry is evidence, not truth: anyone who can write the (shared) cache folder can write one.
Before an entry is used its fields are type-checked, its status fields checked against each other, and
its state solved fresh in OpenDSS (one power flow): the state must be feasible and worth the weighted
value the entry claims (an ``infeasible`` entry: its post-outage state must really fail). An entry that
disagrees is refused, naming why, as is one whose shown figures (closed breakers, kW, share of generation)
disagree with those the fresh solve gives."""

from __future__ import annotations

import math

from ..grid import RestorationGrid
from ..grid.powerflow import GridResult

STATUSES = ("optimal", "bounded", "infeasible")
NUMBERS = ("optimum_weighted", "optimum_kw", "optimum_rated_kw", "upper_bound_weighted", "seconds")
TOLERANCE = 1e-6  # relative: the weighted value is a sum of rated kW x weight, exact up to float rounding
FLOW_TOLERANCE = 1e-4  # relative: what a power flow gives (losses, DER output) within OpenDSS's convergence


def _close(a: float, b: float, tolerance: float = TOLERANCE) -> bool:
    return abs(a - b) <= tolerance * max(1.0, abs(a), abs(b))


def agrees(written, fresh, tolerance: float = FLOW_TOLERANCE) -> bool:
    """A shown figure of the entry against the fresh solve's: numbers within ``tolerance`` (solves started
    from other previous solutions differ within the power flow's convergence), lists and mappings item by
    item, the rest equal. The answer's claims (feasible, weighted, rated kW) are :func:`entry_problem`'s."""
    if isinstance(fresh, bool) or fresh is None or isinstance(fresh, str):
        return written == fresh
    if isinstance(fresh, (int, float)):
        return isinstance(written, (int, float)) and not isinstance(written, bool) and math.isfinite(written) \
            and _close(written, fresh, tolerance)
    if isinstance(fresh, list):
        return isinstance(written, list) and len(written) == len(fresh) and \
            all(agrees(w, f, tolerance) for w, f in zip(written, fresh))
    if isinstance(fresh, dict):
        return isinstance(written, dict) and written.keys() == fresh.keys() and \
            all(agrees(written[k], v, tolerance) for k, v in fresh.items())
    return written == fresh


def entry_problem(grid: RestorationGrid, entry: dict) -> tuple[str | None, GridResult | None]:
    """(why the entry cannot be believed, or None; the fresh solve of its state when it got that far)."""
    status, feasible, state = entry["status"], entry["feasible"], entry["optimum_state"]
    if status not in STATUSES:
        return f"status {status!r} is not one of {list(STATUSES)}", None
    if not isinstance(feasible, bool) or feasible != (status != "infeasible"):
        return f"feasible {feasible!r} disagrees with status {status!r}", None
    for key in NUMBERS:
        value = entry[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return f"{key} {value!r} is not a finite number", None
    n = len(grid.breaker_names)
    if not (isinstance(state, list) and len(state) == n and all(type(s) is int and s in (0, 1) for s in state)):
        return f"optimum_state is not a list of {n} 0/1 breaker states", None
    if not feasible:
        if tuple(state) != grid.post_outage_state or entry["optimum_weighted"] != 0:
            return "an infeasible answer must hold the post-outage state and 0 weighted", None
        result = grid.evaluate_fresh(state)
        return ("it says infeasible, but the post-outage state passes in OpenDSS" if result.feasible else None), result
    result = grid.evaluate_fresh(state)
    if not result.feasible:
        return f"its state fails in OpenDSS ({', '.join(result.violations[:3])})", result
    if not _close(result.restored_weighted, entry["optimum_weighted"]):
        return (f"optimum_weighted {entry['optimum_weighted']} but its state restores {result.restored_weighted:.6f} "
                f"weighted in OpenDSS"), result
    if not _close(result.restored_rated_kw, entry["optimum_rated_kw"]):
        return f"optimum_rated_kw {entry['optimum_rated_kw']} but its state restores {result.restored_rated_kw:.6f}", result
    if entry["upper_bound_weighted"] < entry["optimum_weighted"] * (1 - TOLERANCE) - TOLERANCE:
        return f"upper_bound_weighted {entry['upper_bound_weighted']} is below its own answer", result
    return None, result
