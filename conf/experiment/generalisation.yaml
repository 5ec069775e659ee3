# @package _global_
# The generalisation study (docs/findings.md, "Do the findings generalise?"): every Table 1 row,
# DAgger (row 9), SC without a warm start (row 10), BC at DAgger's label count (row 11) and the
# human, each also evaluated on a held-out road (track@eval_track=generated: the generator's
# seed 1, a road none of them was trained on), for both driver families (demos.driver: the
# two-level Donges model and the two-point model, docs/human.md), in a CROSSED design of 3
# demonstration seeds (the driver) x 2 training seeds, 6 runs per row and family (the fewest
# a verdict needs at level 0.95), as ONE sweep with one MLflow parent run:
#
#   python -m mpcil.run -m experiment=generalisation          # 12 rows x 6 x 2 families = 144 jobs
#   python -m mpcil.findings                                  # F1-F7, Q1, and Q2-Q4
#   python -m mpcil.table --track heldout                     # Table 1 on the held-out road
#
# Q2 reads the rows' CL on both roads, Q4 rows 9 and 11, Q3 the two families. One family alone
# (72 jobs; a later launch with both reuses them): add demos.driver=donges to the command.
defaults:
  - override /hydra/launcher: joblib2
  - override /track@eval_track: generated   # seed 1 (conf/track/generated.yaml)

hydra:
  sweeper:
    params:
      +experiment@_global_: >-
        row8_nnmpc_sl_sc_rate_d9_72,row10_nnmpc_sc_rate_d9_72,row7_nn_bc_sc,row9_nn_dagger,row11_nn_bc_labels,row2_mpc_bc,row6_nnmpc_sl_bc_rate_d9_72,row1_nn_bc,row3_nnmpc_sl,row4_nnmpc_sl_rate,row5_nnmpc_sl_rate_d9_72,human
      seed: 0,1
      demos.seed: 0,1,2
      demos.driver: donges,two_point
