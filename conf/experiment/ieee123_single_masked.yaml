# @package _global_
# IEEE123, single agent (one DQN over every breaker), invalid-action masking + joint repair.
# Paper: 96.04 % of 2400 kW (masked, multi- and single-agent), 91.88 % single unmasked, multi unmasked did not converge; 1500 episodes.
defaults:
  - override /feeder: ieee123
task: train
experiment_name: ieee123_single_masked
env:
  horizon: 26   # one switch per step: as many steps as breakers, so any state is reachable
  masked: true
  single_agent: true
train:
  episodes: 500
  eps_decay: 0.01
