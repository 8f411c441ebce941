# @package _global_
# IEEE8500, single agent (one DQN over every breaker), invalid-action masking + joint repair.
# Paper: 86.96 % of 2400 kW after 2000 episodes (single agent failed); the paper's budget.
defaults:
  - override /feeder: ieee8500
task: train
experiment_name: ieee8500_single_masked
env:
  horizon: 150   # the multi-agent horizon x agents: the same breaker switchings per episode as the multi-agent run
  masked: true
  mask_check: budget   # masks from the exact budget screen; the repair's joint check runs OpenDSS
  single_agent: true
train:
  episodes: 2000
  eps_decay: 0.003
  updates_per_episode: 5   # fewer, larger gradient steps than the default 10 x 64
agent:
  batch_size: 128
