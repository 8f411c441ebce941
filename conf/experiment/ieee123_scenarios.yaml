# @package _global_
# IEEE123, five agents trained on a fresh outage scenario per episode (scenario=random: DER availability,
# demand, drawn priorities, out-of-service breakers, faulted sections), each seeing its local
# observation; evaluated with task=evaluate on the disjoint test split beside the baselines and the
# per-scenario optimum (docs/scenarios.md).
defaults:
  - override /feeder: ieee123
  - override /scenario: random
  - override /execution: turns
task: train
experiment_name: ieee123_scenarios
env:
  horizon: 15
  masked: true
  single_agent: false
  observation: local
  mask_check: budget
  reward: gain   # each step rewards the increase of the restored share, so an episode's return is the final share
agent:
  batched: true
  gamma: 0.7
train:
  episodes: 1500
  eps_decay: 0.004
  eval_every: 25
  demonstrations: 1000   # DQN from demonstrations: the look-ahead greedy's episodes on teacher-split scenarios
  teacher: greedy_multi   # the look-ahead greedy's best of three rankings
  # the executed checkpoint: the check that restored most on 20 validation scenarios, each check run
  # with the policy's execution recipe (agents taking turns, then the screened completion)
  best_by: most_restored
  validation_scenarios: 20
  demo_margin: 0.1
# Speed settings: masks from the exact budget screen (the repair's joint OpenDSS check enforces the
# other limits, as on IEEE8500) and every agent updated in one batched call. The paper's MLP, not the
# IEEE13 file's breaker networks. What was tried instead of these settings: docs/experiments.md.
