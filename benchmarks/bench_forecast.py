"""The island's phase forecast against the power flow: along random feasible restorations of validation
scenarios, every close that adds load is forecast (the reference's largest phase loading after it) and
then solved; prints the forecast's errors and how many closes the phase screen holds back that would pass.

    python benchmarks/bench_forecast.py ieee13 --scenarios 40
"""

from __future__ import annotations

import argparse

import numpy as np

from marl_restore.config import compose
from marl_restore.env import RestorationEnv
from marl_restore.env.observations import FORECAST_MARGIN
from marl_restore.tasks.evaluate import draw_scenario, sampler


def single_closes(env, state, result):
    """(forecast, solved result, next state) of every close of ``state`` that adds load."""
    grid, observer = env.grid, env.observer
    reference = grid._energized_islands(state)[2]
    for group in env.group_names:
        label = observer.island_of(group, state)
        if label is None:
            continue
        forecast = observer.phase_forecast(group, state, result, label)
        for k, b in enumerate(env.group_breakers[group]):
            if state[b] or b in grid.forbidden:
                continue
            nxt = tuple(1 if j == b else s for j, s in enumerate(state))
            after = grid.evaluate(nxt)
            if after.converged and after.restored_kw > result.restored_kw + 1e-6:
                yield forecast[k], after.der_phase_loading[reference[label]], after, nxt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("feeder")
    parser.add_argument("--scenarios", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    cfg = compose([f"+experiment={args.feeder}_scenarios", "scenarios.split=val"])
    env = RestorationEnv(args.feeder, cfg.env, seed=0)
    grid, draws, rng = env.grid, sampler(cfg, "val", cfg.scenarios.seed), np.random.default_rng(args.seed)
    limit = 1 + grid.spec.limits.der_tolerance + FORECAST_MARGIN
    errors, held, held_feasible = [], 0, 0
    for i in range(args.scenarios):
        grid.set_scenario(draw_scenario(grid, draws, i))
        env.observer.refresh()
        state = grid.post_outage_state
        result = grid.evaluate(state)
        while True:
            feasible = []
            for forecast, loading, after, nxt in single_closes(env, state, result):
                errors.append(forecast - loading)
                held += forecast > limit
                held_feasible += forecast > limit and after.feasible
                if after.feasible:
                    feasible.append((nxt, after))
            if not feasible:
                break
            state, result = feasible[rng.integers(len(feasible))]
    e = np.abs(errors)
    print(f"{args.feeder}: {len(e)} closes on {args.scenarios} val scenarios; forecast error mean {e.mean():.4f}, "
          f"p99 {np.quantile(e, 0.99):.4f}, max {e.max():.4f}; the phase screen holds back {held}, "
          f"of which {held_feasible} would pass")


if __name__ == "__main__":
    main()
