# @package _global_
# IEEE8500, ten agents trained on a fresh outage scenario per episode (scenario=random), local
# observations; masks from the exact budget screen with the repair's joint OpenDSS check.
defaults:
  - override /feeder: ieee8500
  - override /scenario: random
task: train
experiment_name: ieee8500_scenarios
env:
  horizon: 15
  masked: true
  mask_check: budget
  single_agent: false
  observation: local
train:
  episodes: 2000
  eps_decay: 0.003
  eval_every: 50
  updates_per_episode: 5
agent:
  batch_size: 128
