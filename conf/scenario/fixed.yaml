# The spec's one outage: every DER at its full kW, every load at its rated demand, the spec's weights,
# every breaker in service (the paper's setting: what the reproduction experiments train on).
kind: fixed
der_available: [1.0, 1.0]
load_scale: [1.0, 1.0]
priority_probability: 0.0
priority_weight: [1.0, 1.0]
stuck_open: 0.0
faulted: 0.0
