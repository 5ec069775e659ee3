# @package _global_
# Sensitivity factor (docs/findings.md): the paper's "2257 samples, divided into batches of
# size 64" read as samples (36 batches per epoch, ~20 windows each). Only rows with an OL stage.
condition: batching_samples
budget:
  ol_batching: samples
