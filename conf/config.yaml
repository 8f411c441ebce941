# marl_restore: base config. Every key is overridable from the command line.
#   python -m marl_restore                               # train + evaluate IEEE13 (short default)
#   python -m marl_restore task=optimum feeder=ieee123
#   python -m marl_restore +experiment=ieee13_masked
defaults:
  - _self_
  - feeder: ieee13
  - env: default

task: optimum        # fetch_feeders | optimum  (train, evaluate, benchmark arrive with their issues)
seed: 0

feeders:
  root: null         # folder holding 13Bus/ 123Bus/ 8500-Node/; null = $MARL_RESTORE_FEEDERS or the user cache
  verify: true       # check every feeder file against feeders/manifest.sha256

optimum:
  max_enumeration_states: 1048576   # exact enumeration up to 2^20 breaker states
  cache: true        # reuse an optimum computed for the same spec (user cache dir)

hydra:
  job:
    chdir: false
