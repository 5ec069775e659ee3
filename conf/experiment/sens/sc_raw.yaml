# @package _global_
# Sensitivity factor (docs/findings.md): state cloning as the paper describes it, without
# mpcil's stabilisation (gradient-norm clipping, best-epoch restore on held-out CL windows).
# Only rows with an SC stage change.
condition: sc_raw
budget:
  sc_grad_clip: null
  sc_restore_best: false
