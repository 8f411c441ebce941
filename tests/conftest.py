"""Shared fixtures: each feeder is compiled once per test run (session scope) and handed out in its base
scenario; tests that change a grid's options build their own."""
import pytest

from marl_restore.grid import RestorationGrid
from marl_restore.grid.scenario import Scenario


@pytest.fixture(scope="session")
def shared_grid():
    """``shared_grid(name, **options)``: a RestorationGrid built once per session per (name, options),
    back in the base scenario (every DER and load as rated, spec weights, nothing out of service)."""

    _grids = {}

    def get(name: str, **options) -> RestorationGrid:
        key = (name, tuple(sorted(options.items())))
        if key not in _grids:
            _grids[key] = RestorationGrid(name, **options)
        grid = _grids[key]
        grid.set_scenario(Scenario())
        return grid

    return get
