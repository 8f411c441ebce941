# @package _global_
# IEEE13, two agents (one DQN per microgrid), no masking: violations get the penalty M and are rolled back.
# Paper: 98.6 % of 2600 kW, converged by episode 300.
defaults:
  - override /feeder: ieee13
task: train
experiment_name: ieee13_unmasked
env:
  horizon: 10
  masked: false
  single_agent: false
train:
  episodes: 300
  eps_decay: 0.02
