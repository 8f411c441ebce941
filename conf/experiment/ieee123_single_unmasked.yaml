# @package _global_
# IEEE123, single agent (one DQN over every breaker), no masking: violations get the penalty M and are rolled back.
# Paper: 96.04 % of 2400 kW, converged by episode 1500. Budgets are the paper's; tuned settings arrive with the performance issue.
defaults:
  - override /feeder: ieee123
task: train
experiment_name: ieee123_single_unmasked
env:
  horizon: 15
  masked: false
  single_agent: true
train:
  episodes: 1500
  eps_decay: 0.004
