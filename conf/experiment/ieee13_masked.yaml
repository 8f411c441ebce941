# @package _global_
# IEEE13, two agents (one DQN per microgrid), invalid-action masking + joint repair.
# Paper: 98.6 % of 2600 kW, converged by episode 300.
defaults:
  - override /feeder: ieee13
task: train
experiment_name: ieee13_masked
env:
  horizon: 10
  masked: true
  single_agent: false
train:
  episodes: 300
  eps_decay: 0.02
