# marl_restore: base config. Every key is overridable from the command line.
#   python -m marl_restore                               # train + evaluate IEEE13 (short default)
#   python -m marl_restore task=optimum feeder=ieee123
#   python -m marl_restore +experiment=ieee13_masked
defaults:
  - schema           # types, ranges and choices of every key: marl_restore/config.py
  - _self_
  - feeder: ieee13
  - env: default
  - scenario: fixed  # fixed: the spec's one outage | random: a fresh outage scenario per episode
  - agent: dqn
  - collector: local # local: in-process (workers=1) or worker processes | ray: TorchRL's Ray collector
  - execution: default  # how a policy is run (training's checks, task=evaluate): default | joint | turns
  - override hydra/job_logging: marl_restore   # plain console lines, the run in <run dir>/__main__.log

task: train          # train | evaluate | optimum | check | freeze | benchmark | report | feeder_map | fetch_feeders | ui_links
seed: 0
plan: null           # task=check: JSON file, a list of breaker states (0/1 lists or closed breaker names)
policy: null         # task=evaluate: a run directory, runs:/RUN_ID, models:/MODEL_ID, greedy, greedy_multi, rollout, greedy_local,
                     #   greedy_local_clock, greedy_island_clock, milp, or plans (evaluate.plans)
experiment_name: ieee13_default   # MLflow run name; set by conf/experiment/*.yaml

train:
  episodes: 150        # the embedded default is a short run; experiments set the paper's budgets
  eps_max: 1.0         # epsilon = eps_min + (eps_max - eps_min) * exp(-eps_decay * episode)
  eps_min: 0.01
  eps_decay: 0.03
  warmup_frames: 64    # transitions in each buffer before the first gradient step
  updates_per_episode: 10   # gradient steps per agent after each collected episode
  repair: true         # the paper's joint-action repair during (masked) training
  refusals: false      # true: each step also stores one masked-out action per agent, rolled back with the
                       #   penalty, so the unmasked decentralized execution knows what the mask ruled out
  demonstrations: 0    # DQN from demonstrations: this many teacher episodes (scenario=random: the teacher split,
                       #   disjoint from train, val and test) kept in each agent's own demonstration buffer; every
                       #   update adds a TD loss and a large-margin loss on a sample of them (0: none)
  teacher: greedy_multi   # greedy: the centralized look-ahead greedy | greedy_multi: its best of three rankings |
                          #   milp: the per-scenario MILP's answer (optimal or bounded, slower)
  demo_margin: 0.05    # the teacher's action must score this much above every other (rewards are fractions of the total)
  demo_weight: 1.0
  eval_every: 5        # greedy decentralized check of the policy (cached power flows), episodes
  validation_scenarios: 5   # scenario=random: the checks run on this many scenarios of the val split
  keep_best: true      # execute the best-checked policy (no violation by construction), not the last
  best_by: fewest_refused   # fewest refused actions, then most restored | most_restored: the other way round
  target_gap: 0.01     # optimality gap that counts as converged (episodes_to_converge)
  checkpoint_every: 50   # episodes between resumable checkpoints (0: only at the end and when a stop is requested)
  resume: null         # RUN_DIR or runs:/RUN_ID: continue that run from its newest good checkpoint (docs/running.md)
  log_every: 25        # episodes per batched MLflow write
  torch_threads: 1
  solution_repeats: 5  # solution_seconds: median over this many timings of the decentralized sequence (fresh solves)
  progress: true
  objective: optimality_gap   # results.json key the task returns (what hydra/sweeper=optuna_lr minimises); null = none

benchmark:            # task=benchmark: the configured set-up against a naive one (no cache, no budget screen,
                      #   mask_check=power_flow), same seed; env/agent/train settings from the config
  env_steps: 200       # seeded random env steps, timed with a cold cache, then replayed with a warm one
  train_episodes: 5    # training episodes (train.py's loop) at the first episode's epsilon (fully random)
  repeats: 5           # decentralized solutions timed (every step solved fresh); the median is reported
  max_seconds: 60      # cap per measurement (in practice only the naive one reaches it); steps actually done are reported
  lever_repeats: 3     # batched against per-agent updates, 1 against 2 worker processes: runs each (median, spread)
  optimum_scenarios: 10  # random test-split scenarios: per-scenario optimum, fresh cold MILP against the reused, warm-started one

scenarios:           # the held-out set task=evaluate runs on and task=freeze writes (disjoint from training's by construction)
  split: test
  count: 100
  seed: 0

evaluate:
  resume: null       # a task=evaluate run directory: its rows so far (an interrupted run's) are kept, the rest run
  frozen: null       # a task=freeze file: the evaluation runs its scenarios (checked against what the sampler draws)
                     #   against its optima (re-checked in OpenDSS); its scenario set replaces scenario and scenarios
  plans: null        # policy=plans: JSON {scenario name: [breaker states, each closed breaker names or 0/1]} of an
                     #   external method, each state checked before it is switched to, scored against evaluate.frozen

rollout:             # task=evaluate policy=rollout: each step scores candidate moves by completing the scenario
                     #   with the base policy from each, and follows the best complete plan found so far
  candidates: 8      # moves scored per step: the plan's next one, each ranking's best, then per kW (1: the base's plan)
  base: greedy_multi # greedy_multi: the look-ahead greedy's best of three rankings | greedy: per kW alone

tracking:
  uri: null            # null = $MLFLOW_TRACKING_URI or sqlite mlflow.db in the working directory
  timeout: 5           # seconds a store request may take; a store that does not answer at start-up is an error
  retry_seconds: 60    # a store failing mid-run: training goes on, deliveries are retried (back-off up to this),
                       #   the end retries this long, then writes everything to <run dir>/fallback/mlflow.db
  log_checkpoints: false   # upload checkpoints/ and the replay buffers (MBs per run) to the store too

report:                # task=report: Table I, figures and report.csv from the MLflow store (tracking.uri)
  feeders: [ieee13, ieee123, ieee8500]   # MLflow experiments (one per feeder); Table I rows of absent ones show as missing
  dir: null            # the report folder (report.md, report.csv, PNGs); null = the Hydra run directory
  standings: true      # also write standings.md there: per feeder and held-out test scenario set, the newest task=evaluate run of each policy
  readme: false        # true: rewrite the table between README.md's <!-- standings:begin --> and <!-- standings:end --> lines (README.md of the current directory)

feeders:
  root: null         # folder holding 13Bus/ 123Bus/ 8500-Node/; null = $MARL_RESTORE_FEEDERS or the user cache
  verify: true       # check every feeder file against feeders/manifest.sha256

optimum:
  method: auto       # auto: enumeration up to max_enumeration_states, the MILP above | enumeration | milp
  max_enumeration_states: 1048576   # exact enumeration up to 2^20 breaker states
  cache: true        # reuse an optimum solved before for the same spec, feeder files, options and code (user cache dir)
  milp:              # bound MILP (HiGHS or SCIP) + OpenDSS checks and cuts until proven (docs/optimum.md)
    gap: 1.0e-4      # relative gap (bound - answer) / bound at which the answer counts as optimal
    time_limit: 900  # seconds for the whole proof loop; when it ends first the status is "bounded"
    max_rounds: 5000 # MILP solve + OpenDSS check rounds, the same cap (highs only)
    solver: scip     # scip: one SCIP branch-and-cut tree per island, the OpenDSS check a lazy constraint |
                     #   highs: rounds of fresh HiGHS solves, each candidate checked and cut (same rows and cuts)
  workers: 1         # processes solving per-scenario optima at once (optimum.parallel.fill_optima; spawned, one grid each)

map:
  state: optimum     # task=feeder_map highlights: optimum (the optimum task's answer) | post_outage | none (layout only)

ui:
  url: http://127.0.0.1:5000   # task=ui_links: the MLflow UI's address its links start with (make ui: UI_PORT)

hydra:
  job:
    chdir: false
  callbacks:   # a multirun lists every job in <sweep dir>/sweep_summary.json; failed jobs make it exit non-zero
    sweep_summary:
      _target_: marl_restore.sweeps.SweepSummary
  run:   # microseconds + names: parallel launches from one folder never share a run directory
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}_${task}_${experiment_name}_seed${seed}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}_${experiment_name}_seed${seed}
