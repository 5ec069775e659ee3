# @package _global_
# Sensitivity factor (docs/findings.md): the same sentence read as batches of 64 two-second
# windows (11 batches per epoch). Only rows with an OL stage.
condition: batching_windows
budget:
  ol_batching: windows
