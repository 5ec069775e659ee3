# @package _global_
# Beyond Table 1: NN, BC + DAgger, delta (d_la '/'), beside row 7 (BC + SC). Not in table1.
#   python -m mpcil.run experiment=row9_nn_dagger
defaults:
  - override /policy: nn
  - override /algo: dagger
  - override /action: delta
  - override /lookahead: d30

row: row9_nn_dagger
