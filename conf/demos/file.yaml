# A user's recorded laps, CSV or Parquet (schema: docs/demos.md). Set demos.path=...
_target_: mpcil.demos.FileDemos
path: ???                  # relative paths are resolved against the launch directory
# Channels accepted although they hold one value in every row (of d, phi, delta, beta, yaw_rate,
# a_y), e.g. [beta] for a logger that writes a constant side-slip. Empty (default): a dead or
# constant channel is refused with one line (docs/demos.md, "Dead, constant and lagged channels").
allow_constant: []
