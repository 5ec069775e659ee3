# @package _global_
# Row 10 (mpcil's, beyond the paper's table): NN-MPC, SC alone (no open-loop warm start),
# delta_rate, d_la = 9.72 m. The paper (sec. 4.6, last paragraph) reports that SC from random NN
# parameters stays in an unstable local minimum; finding F6 (docs/findings.md) checks it.
defaults:
  - override /policy: nnmpc
  - override /algo: sc
  - override /action: delta_rate
  - override /lookahead: d9_72

row: row10_nnmpc_sc_rate_d9_72
