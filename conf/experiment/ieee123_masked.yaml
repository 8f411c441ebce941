# @package _global_
# IEEE123, 5 agents, 26 breakers (one DQN per microgrid), invalid-action masking + joint repair.
# Paper: 96.04 % of 2400 kW (masked, multi- and single-agent), 91.88 % single unmasked, multi unmasked did not converge; 1500 episodes.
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
