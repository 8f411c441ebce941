"""``task=optimum``: the case's proven optimum (enumeration or the bound MILP), printed and in results.json.

    python -m marl_restore task=optimum feeder=ieee123 [feeder.coupling=isolated]
"""

from __future__ import annotations

from ..config import Config
from ..grid import RestorationGrid
from ..optimum import optimum_from_config
from ..optimum.cache import plain


def optimum_task(cfg: Config) -> dict:
    grid = RestorationGrid.from_config(cfg)
    summary = plain(optimum_from_config(grid, cfg))
    s = summary
    bound = f", bound {s['upper_bound_weighted']:.1f}" if s["method"] == "milp" else ""
    rounds = f", {s['milp_rounds']} MILP round(s)" if s.get("milp_rounds") else ""
    print(f"{grid.spec.name} ({grid.spec.coupling}, {s['der_rating']}) {s['status']} by {s['method']}: "
          f"{s['restored_weighted']:.1f} weighted of {s['controllable_weighted']:.1f} | {s['optimum_rated_kw']:.1f} kW "
          f"rated ({s['restored_kw']:.1f} kW served of {s['available_kw']:.0f} kW DER; {s['critical_kw']:.0f} kW "
          f"critical){bound}{rounds}, closed: {', '.join(s['closed_breakers']) or 'none'}"
          f"{' (from the cache)' if s['cached'] else ''}")
    return {"task": "optimum", **summary}
