# mpcil's --help page (Hydra's hydra/help group). Selected in conf/config.yaml's defaults with
#   - override hydra/help: mpcil
# $APP_CONFIG_GROUPS is filled in by Hydra from the config search path, so options added by
# installed plugins (e.g. plant=kinematic) are listed too.
app_name: mpcil

header: |
  mpcil: MPC-based imitation learning of human-like driving (reproduces Acerbo et al., IFAC 2023).
  One run composes a policy, an algorithm, an action, a look-ahead, a plant, the demonstrations
  and a budget, trains the policy on the demonstrations, rolls it out on the plant and records
  params, metrics and artifacts in MLflow (sqlite:///mlflow.db in the working directory).

  Usage: mpcil-run [group=option ...] [key=value ...]      (or: python -m mpcil.run ...)
         mpcil-run policy=nnmpc algo=sl action=delta_rate lookahead=d9_72 budget=smoke
         mpcil-run -m experiment=table1                   (a sweep: every row of Table 1)
         mpcil-run -m policy=nnmpc algo=sl,sc seed=0,1,2  (a sweep over the comma lists)

footer: |
  Flags and companions:
    mpcil-run --info metrics       the installed metrics (built-ins and mpcil.metrics plugins)
    mpcil-run --cfg job            print the composed config instead of running
    mpcil-run -m ...               multirun: one job per combination, one MLflow parent run
    python -m mpcil.table          Table 1 and Figure 3 from the tracked runs (also: mpcil-table)
    python -m mpcil.findings       the paper's findings checked on those runs (also: mpcil-findings)
  python -m mpcil.recompute      recompute finished runs' metrics (e.g. after installing a metric)
    mlflow ui --backend-store-uri sqlite:///mlflow.db     browse and compare the runs
    mpcil-run --hydra-help         Hydra's flags and groups (hydra/launcher, hydra/sweeper, ...)

  Docs: docs/ in the mpcil repository; start at docs/index.md. Every key with its default and
  unit: docs/config.md; third-party plants, policies, algorithms and metrics: docs/plugins.md.

template: |
  ${hydra.help.header}
  == Config groups (group=option) ==
  $APP_CONFIG_GROUPS

  == Overrides ==
  Any key of the composed config: key=value (e.g. seed=1, plant.steer_lag=0.12, lookahead.d_la=15);
  +key=value adds a key, ~key removes one. Unknown keys and wrong types are rejected before a run.

  ${hydra.help.footer}
