# @package _global_
# IEEE13, single agent (one DQN over all 9 breakers), no masking: violations get the penalty M and are rolled back.
# Paper: 98.6 % of 2600 kW, converged by episode 300.
defaults:
  - override /feeder: ieee13
task: train
experiment_name: ieee13_single_unmasked
env:
  horizon: 20   # the multi-agent horizon x agents: the same breaker switchings per episode as the multi-agent run
  masked: false
  single_agent: true
train:
  episodes: 300
  eps_decay: 0.02
