# @package _global_
# IEEE123, single agent (one DQN over every breaker), no masking: violations get the penalty M and are rolled back.
# Paper: 96.04 % of 2400 kW, converged by episode 1500. 500 episodes suffice here: ieee123_masked
# reached gaps 0 / 0.0084 / 0.0021 (seeds 0-2), 0 violations, about 150 s of training each.
defaults:
  - override /feeder: ieee123
task: train
experiment_name: ieee123_single_unmasked
env:
  horizon: 15
  masked: false
  single_agent: true
train:
  episodes: 500
  eps_decay: 0.01
