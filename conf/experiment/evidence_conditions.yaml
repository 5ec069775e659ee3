# @package _global_
# The evidence study's conditions (docs/findings.md): the two factors of the sensitivity study
# whose verdicts differed from the baseline, batching_windows (rows with an OL stage, and
# DAgger) and commonroad (every row), each crossed over 3 demonstration seeds x 2 training
# seeds, 6 runs per row, as one sweep. Rows a factor does not change are read from the
# baseline sweep (experiment=evidence) by mpcil.findings.
#
#   python -m mpcil.run -m experiment=evidence_conditions      # 120 jobs, paper budget
defaults:
  - override /hydra/launcher: joblib2

hydra:
  sweeper:
    params:
      +experiment@_global_: >-
        [row8_nnmpc_sl_sc_rate_d9_72,sens/batching_windows],[row7_nn_bc_sc,sens/batching_windows],[row9_nn_dagger,sens/batching_windows],[row1_nn_bc,sens/batching_windows],[row2_mpc_bc,sens/batching_windows],[row3_nnmpc_sl,sens/batching_windows],[row4_nnmpc_sl_rate,sens/batching_windows],[row5_nnmpc_sl_rate_d9_72,sens/batching_windows],[row6_nnmpc_sl_bc_rate_d9_72,sens/batching_windows],
        [row8_nnmpc_sl_sc_rate_d9_72,sens/commonroad],[row7_nn_bc_sc,sens/commonroad],[row10_nnmpc_sc_rate_d9_72,sens/commonroad],[row9_nn_dagger,sens/commonroad],[row1_nn_bc,sens/commonroad],[row2_mpc_bc,sens/commonroad],[row3_nnmpc_sl,sens/commonroad],[row4_nnmpc_sl_rate,sens/commonroad],[row5_nnmpc_sl_rate_d9_72,sens/commonroad],[row6_nnmpc_sl_bc_rate_d9_72,sens/commonroad],[human,sens/commonroad]
      seed: 0,1
      demos.seed: 0,1,2
