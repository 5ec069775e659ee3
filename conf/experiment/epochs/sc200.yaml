# @package _global_
# Epoch study (experiment=epochs, docs/algorithms.md "Training to convergence"): 200 epochs of
# state cloning instead of the paper's 100.
budget:
  sc_epochs: 200
