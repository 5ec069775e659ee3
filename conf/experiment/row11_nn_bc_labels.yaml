# @package _global_
# Beyond Table 1: NN, BC, delta on as many human labels as row 9 (BC + DAgger) trains on, from
# more synthetic laps: row 9 = 10 laps (8,643 samples) + dagger_iterations x CL training windows
# x dagger_steps = 4 x 122 x 100 = 48,800 labels at budget=paper, 57,443 in all; 864.3 samples
# a lap -> 66 laps (57,056 samples, -0.7 %). docs/algorithms.md, "DAgger at equal labels".
#   python -m mpcil.run experiment=row11_nn_bc_labels
defaults:
  - override /policy: nn
  - override /algo: bc
  - override /action: delta
  - override /lookahead: d30

row: row11_nn_bc_labels
demos:
  n_laps: 66
