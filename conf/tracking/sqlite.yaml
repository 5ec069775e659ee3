# MLflow record (docs/tracking.md). A relative sqlite path is resolved against the directory
# the command was launched from (hydra.runtime.cwd), not the job's output directory.
# MLFLOW_TRACKING_URI, if set, wins over the default; so does tracking.uri=... on the command line.
uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///mlflow.db}
experiment: mpcil
# Skip a job whose resolved config already has a FINISHED run (tag mpcil.config_hash).
resume: true
# Where a new experiment keeps its artifacts. Required for a database URI (postgresql://...):
# a directory every machine reaches, or an object store (s3://bucket/path). null: beside the
# SQLite file (mlartifacts/), or the server's choice for http(s)://.
artifact_location: null
# Largest share of the closed-loop lap's MPC solves that may fail: over it the run ends FAILED
# (its metrics are no result), never FINISHED. A share in [0, 1]; null: no limit. Not part of
# the resume hash (nor is the rest of tracking): a finished run stays reused.
max_mpc_failure_share: 0.05
