# @package _global_
# IEEE8500, 10 agents, 77 breakers (one DQN per microgrid), no masking: violations get the penalty M and are rolled back.
# Paper: 86.96 % of 2400 kW after 2000 episodes (single agent failed); the paper's budget.
defaults:
  - override /feeder: ieee8500
task: train
experiment_name: ieee8500_unmasked
env:
  horizon: 15
  masked: false
  single_agent: false
train:
  episodes: 2000
  eps_decay: 0.003
  updates_per_episode: 5   # fewer, larger gradient steps than the default 10 x 64
agent:
  batch_size: 128
