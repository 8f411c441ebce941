# Restoration case: a spec in feeders/ (bundled name or a YAML path).
spec: ieee8500
coupling: null       # null = the spec's mode; networked | isolated
cache_size: 65536    # power-flow results kept per breaker state
