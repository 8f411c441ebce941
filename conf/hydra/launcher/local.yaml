# @package hydra.launcher
# submitit on this machine (the `sweeps` extra): the SLURM launcher's job model (pickled job, its own
# process, logs in <sweep dir>/.submitit/) without a cluster; a rehearsal before hydra/launcher=slurm.
# Every job of the sweep starts at once: keep local sweeps to about one job per core.
defaults:
  - submitit_local
  - _self_
timeout_min: 60      # a job running longer is killed
