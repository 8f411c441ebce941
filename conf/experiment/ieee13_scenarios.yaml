# @package _global_
# IEEE13, two agents trained on a fresh outage scenario per episode (scenario=random: DER availability,
# demand, drawn priorities, out-of-service breakers, faulted sections), each seeing its local
# observation and its island's messages, the island's best bid switching each step
# (docs/communication.md); trained by value decomposition (VDN) from demonstrations; evaluated with
# task=evaluate on the disjoint test split beside the baselines and the per-scenario optimum.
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
  communication: island  # island aggregates in the observation; one switching per island and step, by bids
  bids: advantage        # each bid is the action value less the agent's value of staying
agent:
  network: breakers      # one MLP shared by an agent's breakers (agents/networks.py)
  algorithm: vdn         # TorchRL's QMixerLoss with VDNMixer over the agents' networks, plus the island margin
train:
  episodes: 1500
  eps_decay: 0.005
  eval_every: 25
  demonstrations: 300    # DQN from demonstrations: the teacher's episodes on teacher-split scenarios
  teacher: greedy_multi   # the look-ahead greedy's best of three rankings
  demo_margin: 0.05
  best_by: most_restored   # the executed policy: the check that restored most, on 20 validation scenarios
  validation_scenarios: 20
