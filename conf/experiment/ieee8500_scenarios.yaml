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
  episodes: 800           # 26 min on 2 shared cores (1.8-4 s per episode: a fresh IEEE8500 power flow per new state)
  eps_decay: 0.006
  eval_every: 50
  updates_per_episode: 5
  demonstrations: 150     # the look-ahead greedy's episodes on teacher-split scenarios (6 min: 2.5 s each)
  demo_margin: 0.1
agent:
  batch_size: 128
  batched: true           # ten agents' updates in one stacked call
# Seed 0 on 30 test scenarios: 19.8 % mean gap to the per-scenario MILP answer (60 s, mostly bounded),
# 46 % of steps refused; greedy 3.15 %, greedy_local 32.8 %, the fixed-case ieee8500_masked policy 27.4 %.
