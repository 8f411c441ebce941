# @package _global_
# IEEE123, five agents trained on a fresh outage scenario per episode (scenario=random: DER availability,
# demand, drawn priorities, out-of-service breakers, faulted sections), each seeing its local
# observation; evaluated with task=evaluate on the disjoint test split beside greedy, greedy_local and
# the per-scenario optimum.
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
  reward: gain   # with gamma 0.7: 13.3 / 11.9 / 13.1 % mean gap, 3.8 / 5.5 / 6.4 % with fill=greedy_local at
                 #   evaluation (seeds 0-2); the level reward with gamma 0.9: 14.4 / 14.6 %, 8.3 / 7.1 % (seeds 0-1)
agent:
  batched: true
  gamma: 0.7
train:
  episodes: 1500
  eps_decay: 0.004
  eval_every: 25
  demonstrations: 1000   # DQN from demonstrations: the look-ahead greedy's episodes on teacher-split scenarios
  teacher: greedy_multi   # the greedy's best of three rankings (1.51 % on the test split against 2.76 %): seeds 0-2
                          #   4.22 / 5.67 / 5.51 % mean gap (p95 15.2 / 26.4 / 24.3 %) evaluated turns=true
                          #   fill=greedy_local_priority phase_screen=true, against 4.22 / 6.32 / 6.13 % (p95 22.6 /
                          #   27.5 / 28.2 %) with train.teacher=greedy, which gave every row of this file's comments below
  # the executed checkpoint: the one that restored most on 20 validation scenarios executed as
  # task=evaluate turns=true fill=greedy_local_budget runs it (seeds 0-2: 5.57 / 7.78 / 8.18 % there,
  # against 5.57 / 7.53 / 18.33 % with the default joint-step checks, fewest refused first, 5 scenarios)
  # Evaluated turns=true fill=greedy_local_priority (the screen on ordinary load only): 4.57 / 6.77 / 6.41 %,
  # refused 7.3-9.5 %. Retrained with check_execution=turns_priority: 6.19 / 6.62 / 6.28 %, not adopted.
  # The runs select checkpoints at episodes 50 / 100 / 50: train.episodes=300 eval_every=10
  # validation_scenarios=50 gives 4.25 / 7.02 / 6.41 % (the same median) in 61-81 s of training instead
  # of 208-257 s; 30 updates per episode 4.72 / 6.30 %, agent.hidden=[256,256] 6.96 / 6.19 % (seeds 0-1).
  best_by: most_restored
  validation_scenarios: 20
  demo_margin: 0.1
# Before reward gain and gamma 0.7 (level, 0.9), seeds 0-2: 14.3 / 14.5 / 12.5 % mean gap (13 min each, three at once). Earlier: seed 0 12.9 % in 7.6 min (3000 episodes without
# demonstrations: 15.9 / 17.2 / 17.3 % over seeds 0-2 in 15 min each); 300 demonstrations, margin 0.05,
# 3000 episodes: 16.1 %; 3000 demonstrations: 15.2 %; margin 0.3 with demo_weight 3: 14.0 % (seed 0).
# Speed settings (3000 episodes trained in 10.3 min on 2 cores, three seeds at once): masks from the
# exact budget screen (the repair's joint OpenDSS check enforces the other limits, as on IEEE8500) and
# every agent updated in one batched call.
# The IEEE13 file's breaker networks, refusals and no-opening did worse here (mean gap on 100 test
# scenarios): breakers + refusals + no opening, 1000 episodes, seeds 0-2: 33, 38, 26 %; the MLP at 500
# episodes (eps_decay 0.01): refusals + no opening, seeds 0-2: 41, 42, 37 %; no opening alone 33 %;
# neither 37 % (seed 0). So the MLP with these settings stays.
# env.reward=gain (seeds 0-2): 13.5 / 11.2 / 13.3 % mean gap, 7.2 / 22.8 / 5.3 % refused (level: 13.7 / 12.5 / 11.8 %, 17.7 / 18.9 / 16.7 %).
# Idle steps terminal in the TD targets (a joint action that changes nothing ends the episode for learning,
# as execution stops there; with env.reward=gain), seed 0: 19.1 % mean gap against 13.5 % without, the
# policies still stopping after 4.3 steps (4.4 without), so it was not merged.
# The discount with env.reward=gain, seed 0: agent.gamma 0.5 15.5 %, 0.7 13.3 %, 0.9 13.5 % mean gap (about 4 steps
# each before every agent stays); with fill=greedy_local 0.5 6.3 %, 0.7 3.8 % (docs/scenarios.md), hence 0.7.
