"""``task=fetch_feeders``: fetch (or verify) the IEEE feeder cache."""

from __future__ import annotations

import logging

from ..grid.feeders import FEEDER_DIRS, feeder_root, fetch


def fetch_task(cfg) -> dict:
    """``task=fetch_feeders``: fetch (or verify) the feeder cache."""
    root = fetch(feeder_root(cfg.feeders.root))
    logging.getLogger(__name__).info(f"feeders ready and verified in {root}")
    return {"task": "fetch_feeders", "root": str(root), "feeders": list(FEEDER_DIRS), "status": "complete"}
