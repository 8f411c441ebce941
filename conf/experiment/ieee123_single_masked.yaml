# @package _global_
# IEEE123, single agent (one DQN over every breaker), invalid-action masking + joint repair.
# Paper: 96.04 % of 2400 kW (masked, multi- and single-agent), 91.88 % single unmasked, multi unmasked did not converge; 1500 episodes.
defaults:
  - override /feeder: ieee123
task: train
experiment_name: ieee123_single_masked
env:
  horizon: 75   # the multi-agent horizon x agents: the same breaker switchings per episode as the multi-agent run
  masked: true
  single_agent: true
train:
  episodes: 1500   # the paper's IEEE123 budget (the multi-agent rows train 500)
  eps_decay: 0.0033   # epsilon at eps_min by the last episodes, as 0.01 does over 500
