# @package _global_
# IEEE123, 5 agents, 26 breakers (one DQN per microgrid), invalid-action masking + joint repair.
# Paper: 96.04 % of 2400 kW, converged by episode 1500. 500 episodes suffice here: ieee123_masked
# reached gaps 0 / 0.0084 / 0.0021 (seeds 0-2), 0 violations, about 150 s of training each.
defaults:
  - override /feeder: ieee123
task: train
experiment_name: ieee123_masked
env:
  horizon: 15
  masked: true
  single_agent: false
train:
  episodes: 500
  eps_decay: 0.01
