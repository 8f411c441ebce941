# @package hydra.launcher
# SLURM array job (submitit, the `sweeps` extra): one array task per sweep job, submitted from a login node.
#   python -m marl_restore -m hydra/launcher=slurm hydra.launcher.partition=cpu \
#     tracking.uri=http://TRACKING_HOST:5000 +experiment=ieee123_masked seed=0,1,2
# Every field is overridable (hydra.launcher.KEY=...); other sbatch options go in additional_parameters.
defaults:
  - submitit_slurm
  - _self_
partition: null      # sbatch --partition; null = the cluster's default partition
account: null        # sbatch --account, where the cluster charges a project
timeout_min: 120     # wall time per job, minutes
cpus_per_task: 1     # training is single-threaded (train.torch_threads=1)
mem_gb: 4            # per job; see `sacct -j JOBID -o MaxRSS` after a first run to trim it
array_parallelism: 32   # jobs of the array running at once
max_num_timeout: 0   # no requeue on timeout: a resumed run would start a new MLflow run
setup: []            # shell lines before the job, e.g. ["source ~/venvs/marl/bin/activate"]
additional_parameters: {}   # any other sbatch option, e.g. {qos: short, mail-type: END}
