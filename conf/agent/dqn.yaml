# Independent DQN per agent (types and ranges: marl_restore.config.AgentConfig).
hidden: [64, 64]       # MLP hidden layer sizes
lr: 1.0e-3             # Adam learning rate
gamma: 0.9             # discount
double_dqn: true
loss_function: l2      # l2 | l1 | smooth_l1
buffer_size: 20000     # replay capacity per agent (transitions)
batch_size: 64
target_update: hard    # hard: copy every k_max optimizer steps (the paper) | soft
k_max: 100
tau: 0.01              # soft update rate
grad_clip: 10.0
batched: false         # true: every agent's Q-network and target trained in one batched call (stacked, padded
                       #   parameters; the same steps up to float rounding, so a run drifts
                       #   from the per-agent one); false: one DQNLoss per agent after another
network: mlp           # mlp: one MLP over the observation (the paper) | breakers: one small MLP shared by the
                       #   agent's breakers scores each from its own features (env.observation=local; agents/networks.py)
algorithm: iql         # iql: independent DQNs (the paper) | vdn: the agents' values summed into the team's (TorchRL
                       #   QMixerLoss + VDNMixer; agents/mixing.py)
