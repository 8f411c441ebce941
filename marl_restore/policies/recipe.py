"""One execution recipe (the ``execution`` config group), built the same way for ``task=evaluate`` and for
training's checks, so the policy a run selects is the policy it is evaluated as.

Under ``env.communication=island`` every recipe is the island's bidding (:mod:`.island`).
``joint`` (the paper's): every agent acts at each step, the joint action checked in OpenDSS before it is
carried out. ``turns``: the agents take turns from the first step, then the local greedy completion with
the budget screen on ordinary load (``fill=greedy_local_priority``), each behind the own-phase screen.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from ..config import ExecutionConfig, group_defaults
from ..config_rules import island_problem
from ..errors import ConfigError
from .budget import LocalBudget
from .execution import Choose, execute
from .greedy import GreedyLocal
from .island import execute_island
from .phase import phase_screened

DEFAULT = "joint"  # the recipe of a run that names none


def default_recipe() -> ExecutionConfig:
    return group_defaults(ExecutionConfig, f"execution/{DEFAULT}.yaml")


def resolved(given: ExecutionConfig, base: ExecutionConfig | None = None) -> ExecutionConfig:
    """``base`` (None: :data:`DEFAULT`'s recipe; a trained run's, in task=evaluate) with the keys ``given`` sets."""
    return dataclasses.replace(resolved(base) if base is not None else default_recipe(), **given.given())


def executor(env, choose: Choose, recipe: ExecutionConfig | None) -> Callable[..., dict]:
    """``run(fresh=True, seed=0)``: ``choose`` (e.g. a :class:`~marl_restore.policies.LearnedPolicy`) executed
    on ``env``'s active scenario as ``recipe`` says (its unset keys and None: :data:`DEFAULT`'s)."""
    recipe = resolved(recipe or ExecutionConfig(None, None, None))
    if env.config.communication == "island":  # the island's bids decide who acts (policies/island.py)
        problem = island_problem(env.config, recipe)
        if problem:
            raise ConfigError(problem)
        return lambda fresh=True, seed=0: execute_island(env, choose.values, fresh=fresh, seed=seed)
    fill = None if recipe.fill == "none" else LocalBudget(env, GreedyLocal(env), priority=True)
    policy = phase_screened(env, choose, recipe.phase_screen, bound=fill)  # the closes share the fill's island bound
    fill = phase_screened(env, fill, recipe.phase_screen)
    return lambda fresh=True, seed=0: execute(env, policy, fresh=fresh, seed=seed, fill=fill, turns=recipe.turns)


def label(recipe: ExecutionConfig | None, communication: str = "none") -> str:
    """A short name of the recipe: ``island`` (env.communication=island), ``joint``, ``turns`` or its keys
    where they differ from both."""
    if communication == "island":
        return "island"
    recipe = resolved(recipe or ExecutionConfig(None, None, None))
    for name in ("joint", "turns"):
        if recipe == group_defaults(ExecutionConfig, f"execution/{name}.yaml"):
            return name
    return ",".join(f"{k}={v}" for k, v in vars(recipe).items())
