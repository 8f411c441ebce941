"""Exact optimum by enumeration: every breaker state solved in OpenDSS (small cases)."""

from __future__ import annotations

import itertools

from ..errors import ConfigError
from ..grid import RestorationGrid


def enumerate_optimum(grid: RestorationGrid, max_states: int = 1 << 20) -> dict:
    """Every breaker state solved in OpenDSS; the best feasible one by weighted restored load.
    Exact, so its answer is its bound (status ``optimal``), or ``infeasible`` when no state passes."""
    n = len(grid.breaker_names)
    if 2 ** n > max_states:
        raise ConfigError(f"optimum.max_enumeration_states: {grid.spec.name} has 2^{n} states, above {max_states}")
    best, feasible = None, 0
    for state in itertools.product((0, 1), repeat=n):
        if not grid.is_feasible(state):
            continue
        result = grid.evaluate(state)
        feasible += 1
        # Ties: prefer more served kW (to the watt: constant-power loads serve their rating, and the
        # engine's dispatch tolerance moves served kW by about 1e-5), then fewer closed breakers.
        key = (round(result.restored_weighted, 6), round(result.restored_kw, 3), -sum(state))
        if best is None or key > (round(best.restored_weighted, 6), round(best.restored_kw, 3), -sum(best.state)):
            best = result
    status = "optimal" if best is not None else "infeasible"
    best = best or grid.evaluate(grid.post_outage_state)
    return {"method": "enumeration", "status": status, "states_checked": 2 ** n, "states_feasible": feasible,
            "best": best, "upper_bound_weighted": best.restored_weighted if status == "optimal" else 0.0}
