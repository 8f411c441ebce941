"""The bound MILP and its OpenDSS proof loop: network.py (what the grid says), model.py (HiGHS rows),
solve.py (solve, check, cut, answer search)."""

from .model import IslandModel
from .network import MILPModelError, Network, read_network
from .solve import solve_milp

__all__ = ["IslandModel", "MILPModelError", "Network", "read_network", "solve_milp"]
