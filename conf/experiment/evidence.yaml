# @package _global_
# The evidence study's baseline (docs/findings.md): every Table 1 row, DAgger (row 9), SC
# without a warm start (row 10) and the human, in a CROSSED design of 5 demonstration seeds
# (the driver: the synthetic human's parameters and laps) x 2 training seeds (initialisation,
# batch order), 10 runs per row, as ONE sweep with one MLflow parent run:
#
#   python -m mpcil.run -m experiment=evidence                 # 110 jobs, paper budget
#   python -m mpcil.findings                                   # verdicts with intervals
#
# Every pair (seed, demos.seed) is a run of its own, so the report can split each row's
# variance into the part that follows the driver and the part that follows the
# initialisation. The conditions whose verdicts differ are swept by experiment=evidence_conditions.
defaults:
  - override /hydra/launcher: joblib2

hydra:
  sweeper:
    params:
      +experiment@_global_: >-
        row8_nnmpc_sl_sc_rate_d9_72,row7_nn_bc_sc,row10_nnmpc_sc_rate_d9_72,row9_nn_dagger,row1_nn_bc,row2_mpc_bc,row3_nnmpc_sl,row4_nnmpc_sl_rate,row5_nnmpc_sl_rate_d9_72,row6_nnmpc_sl_bc_rate_d9_72,human
      seed: 0,1
      demos.seed: 0,1,2,3,4
