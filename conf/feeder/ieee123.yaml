# Restoration case: a spec in feeders/ (bundled name or a YAML path).
spec: ieee123
coupling: null       # null = the spec's mode; networked | isolated
der_rating: null     # null = the spec's (per_phase: every phase current within rating); total: three-phase kVA only (the paper's model)
cache_size: 65536    # power-flow results kept per breaker state
weights: spec        # spec: the spec's load priorities (critical loads 10, others 1) | uniform: every load 1
