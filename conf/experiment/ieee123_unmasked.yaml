# @package _global_
# IEEE123, 5 agents, 26 breakers (one DQN per microgrid), no masking: violations get the penalty M and are rolled back.
# Paper: 96.04 % of 2400 kW, converged by episode 1500. Budgets are the paper's; tuned settings arrive with the performance issue.
defaults:
  - override /feeder: ieee123
task: train
experiment_name: ieee123_unmasked
env:
  horizon: 15
  masked: false
  single_agent: false
train:
  episodes: 1500
  eps_decay: 0.004
