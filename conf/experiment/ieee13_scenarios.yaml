# @package _global_
# IEEE13, two agents trained on a fresh outage scenario per episode (scenario=random: DER availability,
# demand, drawn priorities, out-of-service breakers, faulted sections), each seeing its local
# observation; evaluated with task=evaluate on the disjoint test split beside greedy, greedy_local and
# the per-scenario optimum.
defaults:
  - override /feeder: ieee13
  - override /scenario: random
task: train
experiment_name: ieee13_scenarios
env:
  horizon: 10
  masked: true
  single_agent: false
  observation: local
  mask_check: budget     # the exact budget screen; the repair's joint OpenDSS check enforces the other limits
  opening: false         # agents only close: a learned policy can otherwise end on a close/open oscillation
agent:
  network: breakers      # one MLP shared by an agent's breakers (agents/networks.py): it generalizes to unseen outages
train:
  episodes: 1500
  eps_decay: 0.005
  eval_every: 25
  refusals: true         # execution has no mask: learn that what the budget screen ruled out is refused
  demonstrations: 300    # DQN from demonstrations: the look-ahead greedy's episodes on teacher-split scenarios
  teacher: greedy_multi   # the greedy's best of three rankings (0.20 % on the test split against 0.78 %): seeds 0-2
                          #   0.70 / 0.67 / 0.64 % mean gap (worst 7.3 / 3.9 / 3.6 %, refused 14.4 / 18.4 / 17.0 %), against
                          #   0.82 / 1.74 / 0.54 % (worst 17.9 / 64.3 / 3.6 %, refused 17.2 / 16.8 / 16.2 %) with
                          #   train.teacher=greedy on the same machine, which gave every row of this file's comments below
  demo_margin: 0.05
  best_by: most_restored   # the executed policy: the check that restored most, on 20 validation scenarios
  validation_scenarios: 20
# 100 test scenarios, seeds 0 / 1 / 2: without demonstrations 2.19 / 2.80 / 2.53 % mean gap (median 1.4-2.4 %);
# with them and the default selection (fewest refused first, 5 validation scenarios) 2.88 / 0.78 / 0.50 %
# (seed 0 executes its episode-25 check); this file: 0.69 / 0.78 / 0.60 % (worst 4.4-8.8 %, 16-20 % of
# steps refused); README, docs/scenarios.md.
