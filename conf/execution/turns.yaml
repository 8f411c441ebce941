# The agents take turns from the first step, one per step in group order (no joint actions, so no
# conflicts); once every agent stays, the local greedy completion; each agent whose inverter carries its
# island's unbalance skips the closes its own phase measurements say would overload it.
turns: true
fill: greedy_local_priority   # none | greedy_local_priority: turns closing the local greedy's best breaker,
                              #   the budget screen holding back ordinary load only
phase_screen: true
