# @package _global_
# IEEE8500, ten agents trained on a fresh outage scenario per episode (scenario=random), local
# observations; masks from the exact budget screen with the repair's joint OpenDSS check.
defaults:
  - override /feeder: ieee8500
  - override /scenario: random
  - override /execution: turns
task: train
experiment_name: ieee8500_scenarios
env:
  horizon: 15
  masked: true
  mask_check: budget
  single_agent: false
  observation: local
train:
  episodes: 800
  eps_decay: 0.006
  eval_every: 50
  updates_per_episode: 5
  demonstrations: 150     # DQN from demonstrations: the teacher's episodes on teacher-split scenarios
  teacher: greedy_multi   # the look-ahead greedy's best of three rankings
  demo_margin: 0.1
  # the executed checkpoint: the check that restored most on 20 validation scenarios, each check run
  # with the policy's execution recipe (as ieee123_scenarios)
  best_by: most_restored
  validation_scenarios: 20
agent:
  batch_size: 128
  batched: true           # ten agents' updates in one stacked call
# What was tried instead of these settings: docs/experiments.md.
