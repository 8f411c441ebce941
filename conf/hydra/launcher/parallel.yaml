# @package hydra.launcher
# Local parallel sweep (joblib, the `sweeps` extra): python -m marl_restore -m hydra/launcher=parallel seed=0,1
# Each job is a separate process; one sqlite store is safe (first use is locked). Raise n_jobs to your cores.
defaults:
  - joblib
  - _self_
n_jobs: 2
