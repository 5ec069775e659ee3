# @package _global_
# Epoch study (experiment=epochs, docs/algorithms.md "Training to convergence"): 50 epochs of
# every open-loop stage (BC, SL) instead of the paper's 25.
budget:
  ol_epochs: 50
