"""A learned policy's weights into its agents' Q-networks. The run they come from (a directory,
``runs:/RUN_ID``, ``models:/MODEL_ID``) is fetched by :mod:`marl_restore.tracking.runs`; weights load
with ``torch.load(weights_only=True)``, so a tampered or foreign file is refused and never runs code.
"""

from __future__ import annotations

import io
from typing import Mapping

import torch

from ..errors import ConfigError


def load_weights(agents, weights: Mapping[str, bytes], where: str) -> None:
    """``weights``: group name -> the bytes of its ``policy/<group>.pt`` from the run ``where``."""
    for agent in agents:
        path = f"{where}: policy/{agent.name}.pt"
        if agent.name not in weights:
            raise ConfigError(f"policy: {path} is missing (the run's agents differ from this case's)")
        try:
            agent.qnet.load_state_dict(torch.load(io.BytesIO(weights[agent.name]), weights_only=True))
        except Exception as exc:  # unpickling refused, wrong shapes: never run it
            raise ConfigError(f"policy: {path} is not a policy of this case ({type(exc).__name__})") from None
