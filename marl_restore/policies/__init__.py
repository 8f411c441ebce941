"""Policies that restore a scenario, all executed and checked the same way (:mod:`.execution`): the
learned decentralized agents, the decentralized ``greedy_local`` baseline (and ``greedy_local_clock``, the same on a shared clock; ``greedy_island_clock``, that clock reading its island's broadcast), the centralized look-ahead
``greedy`` (and ``greedy_multi``, its best of three rankings; ``rollout``, the base-policy rollout on either) and the per-scenario optimum (``milp``) as switching plans."""

from .execution import execute, execute_plan
from .greedy import GREEDY_PLANS, GreedyLocal, GreedyLocalClock, greedy_multi_plan, greedy_plan
from .learned import LearnedPolicy
from .rollout import rollout_plan

__all__ = ["GREEDY_PLANS", "execute", "execute_plan", "GreedyLocal", "GreedyLocalClock", "greedy_multi_plan", "greedy_plan", "LearnedPolicy", "rollout_plan"]
