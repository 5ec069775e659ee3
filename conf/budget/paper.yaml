# The paper's training budget (sec. 4.1 and 4.5); batch sizes in windows (see docs/config.md).
_target_: mpcil.algos.Budget
ol_epochs: 25              # epochs of every open-loop stage (BC, SL)
sl_epochs: null            # epochs of the SL stage (null: ol_epochs; the paper gives none)
sc_epochs: 100             # epochs of state cloning
ol_batch: 64               # OL batch size of the paper (windows under ol_batching=windows)
# How the paper's "2257 samples, divided into batches of size 64" reads (docs/config.md):
# windows: batches of ol_batch windows (11 per epoch); samples: as many batches as the paper's,
# ceil(ol_samples / ol_batch) = 36 with one held out (35 steps per epoch, ~20 windows each).
ol_batching: samples
ol_samples: 2257           # the paper's OL sample count (used by ol_batching=samples)
cl_batch: 10               # CL windows (10 s) per batch
max_ol_batches: null       # cap on OL batches per epoch (null: all)
max_cl_batches: null       # cap on CL batches per epoch (null: all)
val_windows: null          # held-out OL windows (null: one batch)
cl_val_windows: null       # held-out CL windows (null: one batch)
sc_grad_clip: 1.0          # SC gradient-norm clip (mpcil's stabilisation; null: none)
sc_restore_best: true      # SC keeps the weights of its best validation epoch (mpcil's)
dagger_iterations: 4       # algo=dagger: rounds of roll out, label, aggregate, retrain
dagger_epochs: 5           # algo=dagger: BC epochs on the aggregate per round
dagger_steps: 100          # algo=dagger: policy steps (0.1 s) per rollout (a CL window)
dagger_windows: null       # algo=dagger: start windows per round (null: all CL training windows)
# The Human row's noise ceiling (docs/metrics.md): held-out human laps, each scored alone by the
# same metrics as a policy's lap (policy=human only; 0 switches a set off).
ceiling_laps: 10           # fresh laps of the run's driver (demos.seed's parameters, new lap noise)
ceiling_drivers: 4         # other drivers: the first seeds 0, 1, ... but demos.seed, demos.n_laps laps each
# The stopping rule (docs/algorithms.md "Training to convergence"), off by default: every stage
# runs its epochs, as the paper's. With stop_patience set, a stage (BC, SL, SC, each DAgger round's
# BC) stops after stop_patience epochs whose validation loss is not below (1 - stop_min_change)
# times the best so far, and keeps its best validation epoch's weights (SC: sc_restore_best).
stop_patience: null        # epochs without improvement before a stage stops (null: no rule)
stop_min_change: 0.0       # relative decrease of the validation loss that counts (0.01: 1 %)
val_share: null            # share of the OL and of the CL windows held out (null: val_windows)
