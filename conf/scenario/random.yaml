# A fresh outage per episode (marl_restore/grid/scenario.py), drawn from the training split's seeded
# stream; task=evaluate draws from the disjoint test split.
kind: random
der_available: [0.5, 1.0]     # each DER's available fraction of its kW (irradiance, fuel), uniform
load_scale: [0.8, 1.2]        # each load's demand multiplier (kW and kvar), uniform
priority_probability: 0.1     # a non-critical breaker section becomes a priority (hospital shelter, pumping)
priority_weight: [2.0, 5.0]   # ... with this weight, uniform (critical loads keep the spec's 10)
stuck_open: 0.05              # a breaker is out of service (stuck open)
faulted: 0.03                 # the section behind a breaker is damaged and stays de-energized
