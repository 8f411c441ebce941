"""TorchRL layer: the restoration MDP over the grid layer (no MLflow here)."""

from .restoration import CENTRAL, RestorationEnv, env_factory, make_env, sampler

__all__ = ["CENTRAL", "RestorationEnv", "env_factory", "make_env", "sampler"]
