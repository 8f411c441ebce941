# @package _global_
# IEEE123, single agent (one DQN over every breaker), no masking: violations get the penalty M and are rolled back.
# Paper: 96.04 % of 2400 kW (masked, multi- and single-agent), 91.88 % single unmasked, multi unmasked did not converge; 1500 episodes.
defaults:
  - override /feeder: ieee123
task: train
experiment_name: ieee123_single_unmasked
env:
  horizon: 26   # one switch per step: as many steps as breakers, so any state is reachable
  masked: false
  single_agent: true
train:
  episodes: 500
  eps_decay: 0.01
