# @package _global_
# IEEE123, five agents trained on a fresh outage scenario per episode (scenario=random: DER availability,
# demand, drawn priorities, out-of-service breakers, faulted sections), each seeing its local
# observation; evaluated with task=evaluate on the disjoint test split beside greedy, greedy_local and
# the per-scenario optimum.
defaults:
  - override /feeder: ieee123
  - override /scenario: random
task: train
experiment_name: ieee123_scenarios
env:
  horizon: 15
  masked: true
  single_agent: false
  observation: local
train:
  episodes: 3000
  eps_decay: 0.002
  eval_every: 25
