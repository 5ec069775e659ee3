# A tiny budget for tests and CI: 2 OL epochs of 2 batches, 1 SC epoch of 1 batch.
_target_: mpcil.algos.Budget
ol_epochs: 2
sc_epochs: 1
ol_batch: 16
cl_batch: 4
max_ol_batches: 2
max_cl_batches: 1
val_windows: 16
cl_val_windows: 4
sc_grad_clip: 1.0
sc_restore_best: true
dagger_iterations: 1
dagger_epochs: 1
dagger_steps: 20
dagger_windows: 4
