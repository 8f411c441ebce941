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
  episodes: 800           # 9-12 min of train_seconds beside one or two other jobs (26 min in an earlier session)
  eps_decay: 0.006
  eval_every: 50
  updates_per_episode: 5
  demonstrations: 150     # the look-ahead greedy's episodes on teacher-split scenarios (2.5 min: 1 s each)
  teacher: greedy_multi   # the greedy's best of three rankings (2.06 % on the test split against 3.30 %; 8-12 min of
                          #   demonstrations instead of 2.5): seeds 0-2 5.35 / 6.24 / 7.41 % mean gap evaluated
                          #   turns=true fill=greedy_local_priority phase_screen=true (p95 16.2-16.5 %), against
                          #   6.05 / 7.83 / 7.94 % (p95 17.4-26.0 %) with train.teacher=greedy; fill=greedy_local_budget
                          #   phase_screen=true 10.10 / 11.28 / 14.41 % against 9.79 / 11.32 / 11.09 %
  demo_margin: 0.1
  # the executed checkpoint: the one that restored most on 20 validation scenarios executed as
  # task=evaluate turns=true fill=greedy_local_budget runs it (as ieee123_scenarios). Evaluated with
  # fill=greedy_local_priority instead: 7.86 / 7.49 / 9.32 % (refused 20-22 %); retrained with
  # env.reward=gain agent.gamma=0.7 check_execution=turns_priority: 7.27 / 9.34 / 9.15 %, not adopted.
  best_by: most_restored
  validation_scenarios: 20
agent:
  batch_size: 128
  batched: true           # ten agents' updates in one stacked call
# 30 test scenarios, evaluated turns=true fill=greedy_local_budget, mean gap to the per-scenario MILP
# answer (60 s, 23 of 30 bounded): this file, seeds 0 / 1 / 2: 10.74 / 10.50 / 14.06 %; without the three check
# keys (default checks) 10.70 / 17.21 / 15.78 % (seeds 0-2; joint steps alone 17.56 / 21.39 / 18.85 %);
# greedy 3.30 %, greedy_local 32.9 % (README, docs/scenarios.md). An earlier session's seed 0: 19.8 %
# with joint steps; the fixed-case ieee8500_masked policy 27.4 %.
