# @package _global_
# The paper's Table I as one sweep: the twelve experiments (IEEE13/123/8500 x masked/unmasked x
# multi/single agent), seeds 0-2, into one MLflow store; then task=report writes the report.
#   python -m marl_restore -m +study=table1                      # every job in turn
#   python -m marl_restore -m +study=table1 hydra/launcher=parallel   # 2 at a time
hydra:
  sweeper:
    params:
      +experiment: ieee13_masked,ieee13_unmasked,ieee13_single_masked,ieee13_single_unmasked,ieee123_masked,ieee123_unmasked,ieee123_single_masked,ieee123_single_unmasked,ieee8500_masked,ieee8500_unmasked,ieee8500_single_masked,ieee8500_single_unmasked
      seed: 0,1,2
