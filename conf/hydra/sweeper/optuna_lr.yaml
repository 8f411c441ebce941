# @package hydra.sweeper
# Optuna search (the `sweeps` extra) over the learning rate and the epsilon decay, minimising the value the
# task returns (train.objective, the optimality gap by default):
#   python -m marl_restore -m hydra/sweeper=optuna_lr +experiment=ieee13_masked train.episodes=20
# 4 trials is a smoke-sized study: with TPE's 10 start-up trials they are random draws; raise n_trials
# (hydra.sweeper.n_trials=40) for a real search. n_jobs trials are launched at a time (with
# hydra/launcher=parallel they run in parallel). Results: optimization_results.yaml in the sweep dir.
defaults:
  - optuna
  - _self_
direction: minimize
n_trials: 4
n_jobs: 2
sampler:
  seed: 0
params:
  agent.lr: tag(log, interval(1e-4, 1e-2))
  train.eps_decay: interval(0.01, 0.1)
