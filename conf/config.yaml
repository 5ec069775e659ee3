# mpcil's Hydra config root (Hydra 1.3). One composed config = one Table 1 row.
#   python -m mpcil.run policy=nnmpc algo=sl action=delta_rate lookahead=d9_72
#   python -m mpcil.run -m experiment=table1
# Every group and option is documented in docs/config.md.
defaults:
  - _self_          # first, so that groups and experiment presets override these values
  - policy: nnmpc   # nn | mpc | nnmpc | human (+ plugins' options)
  - algo: sl
  - action: delta_rate
  - lookahead: d30
  - track: paper          # the road trained on: paper | mirrored | generated (docs/track.md)
  - track@eval_track: null   # held-out road a trained policy is also evaluated on: null (none) | an option of track, e.g. track@eval_track=generated
  - plant: pacejka
  - demos: synthetic
  - budget: paper
  - tracking: sqlite
  - experiment: null
  - override hydra/help: mpcil     # `--help`: mpcil's page (conf/hydra/help/mpcil.yaml)
  # hydra/launcher: basic (Hydra's default); experiment=table1 selects joblib.

# Row label: the MLflow run name and the key `python -m mpcil.table` maps to the paper's rows.
# The experiment presets set it; null derives one from the choices (e.g. nnmpc_sl_delta_rate_d30).
row: null
# Training seed (torch, numpy, Lightning). The demonstrations have their own demos.seed.
seed: 0
# Label of the study condition of this run, logged as the param `condition` (docs/findings.md): baseline = the default choices; the sensitivity study's factor presets set another.
condition: baseline
# torch intra-op threads per job (the joblib launcher runs 2 jobs, one thread each).
threads: 1
# Show a progress bar for demonstrations, training and rollouts.
progress: true
# `info=metrics` lists the installed metrics and exits (same as `--info metrics`).
info: null

# The MPC model f of paper sec. 4.2: the nominal car (linear tyres) of the MPC policies
# (policy.mpc.vehicle), of state cloning's backward pass and of plant=bicycle.
model:
  mass: 1420.0              # kg
  yaw_inertia: 2400.0       # kg m^2
  lf: 1.05                  # m, CoG to front axle
  lr: 1.58                  # m, CoG to rear axle
  cf: 95000.0               # N/rad, front axle cornering stiffness
  cr: 115000.0              # N/rad, rear axle cornering stiffness
  steering_ratio: 15.0      # steering-wheel / road-wheel angle

# Training windows cut from the demonstrations (paper sec. 4.1).
data:
  ol_seconds: 2.0           # s, open-loop window T (BC, SL)
  cl_seconds: 10.0          # s, closed-loop window T (SC)
  overlap: 0.5              # fraction of T two consecutive windows share (paper: T/2)

# Size limits, checked before a file is read or a network allocated (docs/reliability.md). They
# refuse inputs and change no result: not part of the resume hash, not logged as params.
limits:
  demos_file_mb: 200.0      # MB (10^6 bytes), largest demos=file file read (the paper's 10 laps: 1.6 MB)
  policy_params: 10000000   # most trainable parameters of a policy network (the paper's NN: 3,265)

# What a job returns to a sweeper (hydra/sweeper=optuna): a metric of the run and its sense.
objective:
  metric: cl_likelihood     # any metric name of `--info metrics`
  direction: maximize       # maximize | minimize

# The statistics of the findings report (python -m mpcil.findings and a sweep's parent run;
# docs/findings.md). They read finished runs and change none: not part of the resume hash, not params.
findings:
  interval: bca             # bootstrap interval of a clause's mean difference: bca | percentile | basic
  resamples: 9999           # bootstrap resamples (at least 100)
  level: 0.95               # two-sided confidence level of the interval, in (0, 1)
  rng_seed: 0               # seed of the bootstrap's random generator (a reproducible report)
  score: cl_w1              # metric of the second verdict column, read where a clause reads cl_likelihood
  score_direction: minimize # minimize (lower is better: cl_w1 is a distance, m) | maximize

hydra:
  job:
    chdir: false
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra:job.num}
  callbacks:
    mlflow_sweep:
      _target_: mpcil.app.callbacks.MLflowSweepCallback
