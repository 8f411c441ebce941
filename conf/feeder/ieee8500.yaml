# Restoration case: a spec in feeders/ (bundled name or a YAML path).
spec: ieee8500
coupling: null       # null = the spec's mode; networked | isolated
der_rating: null     # null = the spec's (per_phase: every phase current within rating); total: three-phase kVA only (the paper's model)
cache_size: 65536    # power-flow results kept per breaker state
