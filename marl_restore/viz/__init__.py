"""Pictures derived from the feeder data and the runs: feeder maps, training curves, switching sequences."""
