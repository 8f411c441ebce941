"""TorchRL layer: the restoration MDP over the grid layer (no MLflow here)."""

from ..logs import adopt_torchrl
from .restoration import CENTRAL, RestorationEnv, env_factory, make_env, sampler

adopt_torchrl()

__all__ = ["CENTRAL", "RestorationEnv", "env_factory", "make_env", "sampler"]
