# @package _global_
# The sensitivity study (docs/findings.md): Table 1's rows over the choices the paper
# leaves open, one factor at a time against the baseline, 3 training seeds x 3 demonstration
# seeds, as ONE sweep (one MLflow parent run; python -m mpcil.findings --by condition reads it):
#
#   python -m mpcil.run -m experiment=sensitivity                     # 603 jobs
#   python -m mpcil.run -m experiment=sensitivity 'demos.seed=${seed}'  # seeds paired: 201 jobs
#
# Hydra's basic sweeper only sweeps cross products, so the union of the one-factor sweeps is one
# choice sweep over lists of experiment presets (Hydra's "configuring experiments" pattern):
# `[row4_nnmpc_sl_rate,sens/rate_limit]` composes the row preset, then the factor preset of
# conf/experiment/sens/, which sets `condition` and the factor's overrides. A bare row preset is
# the baseline (condition=baseline, the config default). Each factor lists the rows it changes:
#   baseline          rows 1-8, human, 9 (DAgger), 10 (SC without a warm start)
#   batching_windows  rows 1-9 (every row with an OL stage, and DAgger, whose aggregated BC
#                     steps take the OL batch size); budget.ol_batching=windows
#   rate_limit        every row (the demonstrations too); plant.steer_rate_limit=0.8
#   no_mismatch       every row (the demonstrations too); plant.yaw_gain_mismatch=0.0
#   commonroad        every row; plant=commonroad
#   long_preview      every row; demos.driver.cut_preview=4.0 (55.6 m > the NN's 30 m)
#   sc_raw            rows 7, 8, 10; budget.sc_grad_clip=null budget.sc_restore_best=false
# The plant factors keep the default plant's driver (demos.calibration=pacejka): one factor.
# A row a factor does not change is read from the baseline by mpcil.findings. The batching
# factor is the reading that is NOT budget.ol_batching's default (a test checks that every
# listed factor changes the config of every row it lists). Rows 9 and 10 and the human row
# have no OL stage.
defaults:
  - override /hydra/launcher: joblib2

hydra:
  sweeper:
    params:
      +experiment@_global_: >-
        row8_nnmpc_sl_sc_rate_d9_72,row7_nn_bc_sc,row10_nnmpc_sc_rate_d9_72,row9_nn_dagger,row1_nn_bc,row2_mpc_bc,row3_nnmpc_sl,row4_nnmpc_sl_rate,row5_nnmpc_sl_rate_d9_72,row6_nnmpc_sl_bc_rate_d9_72,human,
        [row8_nnmpc_sl_sc_rate_d9_72,sens/batching_windows],[row7_nn_bc_sc,sens/batching_windows],[row9_nn_dagger,sens/batching_windows],[row1_nn_bc,sens/batching_windows],[row2_mpc_bc,sens/batching_windows],[row3_nnmpc_sl,sens/batching_windows],[row4_nnmpc_sl_rate,sens/batching_windows],[row5_nnmpc_sl_rate_d9_72,sens/batching_windows],[row6_nnmpc_sl_bc_rate_d9_72,sens/batching_windows],
        [row8_nnmpc_sl_sc_rate_d9_72,sens/rate_limit],[row7_nn_bc_sc,sens/rate_limit],[row10_nnmpc_sc_rate_d9_72,sens/rate_limit],[row9_nn_dagger,sens/rate_limit],[row1_nn_bc,sens/rate_limit],[row2_mpc_bc,sens/rate_limit],[row3_nnmpc_sl,sens/rate_limit],[row4_nnmpc_sl_rate,sens/rate_limit],[row5_nnmpc_sl_rate_d9_72,sens/rate_limit],[row6_nnmpc_sl_bc_rate_d9_72,sens/rate_limit],[human,sens/rate_limit],
        [row8_nnmpc_sl_sc_rate_d9_72,sens/no_mismatch],[row7_nn_bc_sc,sens/no_mismatch],[row10_nnmpc_sc_rate_d9_72,sens/no_mismatch],[row9_nn_dagger,sens/no_mismatch],[row1_nn_bc,sens/no_mismatch],[row2_mpc_bc,sens/no_mismatch],[row3_nnmpc_sl,sens/no_mismatch],[row4_nnmpc_sl_rate,sens/no_mismatch],[row5_nnmpc_sl_rate_d9_72,sens/no_mismatch],[row6_nnmpc_sl_bc_rate_d9_72,sens/no_mismatch],[human,sens/no_mismatch],
        [row8_nnmpc_sl_sc_rate_d9_72,sens/commonroad],[row7_nn_bc_sc,sens/commonroad],[row10_nnmpc_sc_rate_d9_72,sens/commonroad],[row9_nn_dagger,sens/commonroad],[row1_nn_bc,sens/commonroad],[row2_mpc_bc,sens/commonroad],[row3_nnmpc_sl,sens/commonroad],[row4_nnmpc_sl_rate,sens/commonroad],[row5_nnmpc_sl_rate_d9_72,sens/commonroad],[row6_nnmpc_sl_bc_rate_d9_72,sens/commonroad],[human,sens/commonroad],
        [row8_nnmpc_sl_sc_rate_d9_72,sens/long_preview],[row7_nn_bc_sc,sens/long_preview],[row10_nnmpc_sc_rate_d9_72,sens/long_preview],[row9_nn_dagger,sens/long_preview],[row1_nn_bc,sens/long_preview],[row2_mpc_bc,sens/long_preview],[row3_nnmpc_sl,sens/long_preview],[row4_nnmpc_sl_rate,sens/long_preview],[row5_nnmpc_sl_rate_d9_72,sens/long_preview],[row6_nnmpc_sl_bc_rate_d9_72,sens/long_preview],[human,sens/long_preview],
        [row8_nnmpc_sl_sc_rate_d9_72,sens/sc_raw],[row7_nn_bc_sc,sens/sc_raw],[row10_nnmpc_sc_rate_d9_72,sens/sc_raw]
      seed: 0,1,2
      demos.seed: 0,1,2
