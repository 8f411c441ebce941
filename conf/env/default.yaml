# Restoration environment (marl_restore.env.RestorationEnv). Episodes start from the post-outage
# state (every breaker open); each step every agent switches one of its breakers.
horizon: 10              # steps per episode (then truncated)
masked: true             # true: action_mask marks the actions that keep the grid feasible; false: all True
mask_check: power_flow   # power_flow: each candidate flip solved (exact mask) | budget: the exact power-budget
                         #   screen only; OpenDSS limits enforced by the joint check in repair (Algorithm 1)
opening: true            # false: an agent may not open a closed breaker (masked out, also when unmasked, and
                         #   never asked in execution): restoration closes only, as the optimum's switching plan does
single_agent: false      # true: one group "central" controls every breaker (single-agent baselines)
penalty: -1.0            # M: reward of a joint action that breaks a constraint (the action is rolled back)
reward: level            # level: the paper's restored share every step | gain: its increase (return = final share)
observation: paper       # paper: each agent sees its breakers' status | local: also its DERs' available kW and
                         #   output fraction, its breakers' downstream demand, weight and out-of-service flags
communication: none      # none: each agent acts on its own microgrid's measurements | island: the microgrids
                         #   energized together share island aggregates and bid; the best bid of each island
                         #   switches (env.observation=local; docs/communication.md)
bids: value              # read under island only: what a member bids: value: its best action's Q-value | advantage: that
                         #   less its Q-value of staying (the team's gain under VDN's sum)
