"""collector=ray: TorchRL's RayCollector on a local Ray instance (loopback), two workers."""

from __future__ import annotations

import pytest

from marl_restore.config import compose

pytest.importorskip("ray")


@pytest.mark.slow  # starts Ray and two actors that each build an env: ~1 min on 2 cores
def test_ray_collection_trains_on_two_local_workers():
    import ray

    from test_collection import OVERRIDES, collect

    cfg = compose(OVERRIDES + ["collector=ray"])
    assert (cfg.collector.backend, cfg.collector.workers, cfg.collector.ray_address) == ("ray", 2, None)
    try:
        episodes = collect(cfg, 4, True)
    finally:
        ray.shutdown()
    assert len(episodes) == 4 and all(e.batch_size == (10,) for e in episodes)
    assert not any(bool(e["next", "violation"].any()) for e in episodes)  # masks + repair held in the actors
    # worker 0 and worker 1 ran distinct scenario streams
    assert any(not bool((episodes[i]["next", "reward"] == episodes[i + 1]["next", "reward"]).all()) for i in (0, 2))
