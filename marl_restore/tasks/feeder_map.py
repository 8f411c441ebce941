"""``task=feeder_map``: the case's map as feeder_map.png in the run directory."""

from __future__ import annotations

import logging

from ..grid import RestorationGrid
from ..viz.maps import draw_feeder_map

log = logging.getLogger(__name__)


def feeder_map_task(cfg) -> dict:
    """``task=feeder_map``: the case's map (``map.state``: the optimum found (with its status), the post-outage
    state, or the layout only) as feeder_map.png in the run directory."""
    from ..optimum import optimum_from_config
    from ..results import run_dir

    which = cfg.map.state
    grid = RestorationGrid.from_config(cfg)
    state, extra = None, {}
    if which == "optimum":
        found = optimum_from_config(grid, cfg)
        state = tuple(found["optimum_state"])
        extra = {"optimum_weighted": found["optimum_weighted"], "method": found["method"]}
    elif which == "post_outage":
        state = grid.post_outage_state
    path = draw_feeder_map(grid, state, run_dir() / "feeder_map.png")
    log.info(f"{grid.spec.name} ({grid.spec.coupling}) map, state {which}: {path}")
    return {"task": "feeder_map", "feeder": grid.spec.name, "coupling": grid.spec.coupling, "state": which,
            "png": str(path), "png_bytes": path.stat().st_size, **extra, "status": "complete"}
