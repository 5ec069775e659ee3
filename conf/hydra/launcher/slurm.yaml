# SLURM through submitit (pip install -e ".[cluster]"): one job array per sweep, one CPU per
# job (threads=1). Set the site's partition and a time limit the slowest row fits in; the jobs
# need a shared hydra.sweep.dir and a tracking server every node reaches (docs/tracking.md,
# "A real cluster"). Anything here can be replaced on the command line (hydra.launcher.*).
defaults:
  - submitit_slurm

# The partition (sinfo lists them); null: the cluster's default partition.
partition: null
# Minutes per job: SLURM ends a job at its limit (the run ends FAILED, and the rerun runs it
# again); the launch refuses a value over the partition's own limit.
timeout_min: 60
cpus_per_task: 1
mem_gb: 4
# Jobs of the array running at once (SLURM's %N): at most the cores you may use.
array_parallelism: 64
