# @package _global_
# IEEE123, five agents trained on a fresh outage scenario per episode (scenario=random: DER availability,
# demand, drawn priorities, out-of-service breakers, faulted sections), each seeing its local
# observation and its island's messages, the island's best bid switching each step
# (docs/communication.md); trained by value decomposition (VDN) from demonstrations; evaluated with
# task=evaluate on the disjoint test split beside the baselines and the per-scenario optimum.
defaults:
  - override /feeder: ieee123
  - override /scenario: random
task: train
experiment_name: ieee123_scenarios
env:
  horizon: 25            # one switching per island and step: room for the 17-20 closes a restoration takes
  masked: true
  single_agent: false
  observation: local
  mask_check: budget     # the exact budget screen; the repair's joint OpenDSS check enforces the other limits
  opening: false         # agents only close (restoration never sheds load)
  reward: gain           # each step rewards the increase of the restored share, so an episode's return is the final share
  communication: island  # island aggregates in the observation; one switching per island and step, by bids
  bids: value            # each bid is the action value
agent:
  network: breakers      # one MLP shared by an agent's breakers (agents/networks.py)
  algorithm: vdn         # TorchRL's QMixerLoss with VDNMixer over the agents' networks, plus the island margin
  gamma: 0.7
train:
  episodes: 1500
  eps_decay: 0.004
  eval_every: 25
  demonstrations: 1000   # DQN from demonstrations: the look-ahead greedy's episodes on teacher-split scenarios
  teacher: greedy_multi   # the look-ahead greedy's best of three rankings
  # the executed checkpoint: the check that restored most on 20 validation scenarios, each check run
  # with the policy's own execution (the island's bids)
  best_by: most_restored
  validation_scenarios: 20
  demo_margin: 0.1
