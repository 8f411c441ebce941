"""TorchRL layer: the restoration MDP over the grid layer (no MLflow here)."""

from .restoration import CENTRAL, RestorationEnv

__all__ = ["CENTRAL", "RestorationEnv"]
