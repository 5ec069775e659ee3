# @package _global_
# The epoch study (docs/algorithms.md "Training to convergence"): the rows whose verdicts move
# with the amount of open-loop training, at the paper budget, over the epochs of a stage:
#   rows 3 and 4 (SL only)   OL/SL epochs 25, 50, 100, under both readings of the OL batches
#                            (ol_batching=samples, the default: 33 Adam steps per epoch; windows: 11)
#   row 8 (SL + SC)          SC epochs 100 and 200 (last: the longest jobs)
# Seeds paired (training seed i on demonstration seed i), i = 0, 1: 28 jobs. A finished job is
# reused when the sweep is run again (an interrupted study resumes). Measured on 2 shared cores
# (load 12-15): the 24 jobs of rows 3 and 4 in 29 min; a row 8 job at 100 SC epochs ~25 min.
#
#   python -m mpcil.run -m experiment=epochs progress=false
#   python -m mpcil.curves --row row3_nnmpc_sl --label budget.ol_batching budget.ol_epochs seed \
#       --metrics cl_likelihood diag/sl_gain_d                 # its numbers (docs/algorithms.md)
#
# `[row, epochs/ol50]` composes the row preset, then the epoch preset of conf/experiment/epochs/;
# a bare row preset is the paper's 25 OL and 100 SC epochs.
defaults:
  - override /hydra/launcher: joblib2

demos:
  seed: ${seed}

hydra:
  sweeper:
    params:
      +experiment@_global_: >-
        row3_nnmpc_sl,[row3_nnmpc_sl,epochs/ol50],[row3_nnmpc_sl,epochs/ol100],
        row4_nnmpc_sl_rate,[row4_nnmpc_sl_rate,epochs/ol50],[row4_nnmpc_sl_rate,epochs/ol100],
        [row3_nnmpc_sl,sens/batching_windows],[row3_nnmpc_sl,sens/batching_windows,epochs/ol50],
        [row3_nnmpc_sl,sens/batching_windows,epochs/ol100],
        [row4_nnmpc_sl_rate,sens/batching_windows],[row4_nnmpc_sl_rate,sens/batching_windows,epochs/ol50],
        [row4_nnmpc_sl_rate,sens/batching_windows,epochs/ol100],
        row8_nnmpc_sl_sc_rate_d9_72,[row8_nnmpc_sl_sc_rate_d9_72,epochs/sc200]
      seed: 0,1
