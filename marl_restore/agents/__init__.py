"""Agents: independent DQN per microgrid, epsilon-greedy with the paper's joint-action repair."""

from .dqn import DQNAgent, make_agents
from .selection import JointEpsilonGreedy, epsilon

__all__ = ["DQNAgent", "make_agents", "JointEpsilonGreedy", "epsilon"]
