# Beyond the paper: DAgger (Ross et al. 2011). BC on the human's laps as the warm start, then
# `budget.dagger_iterations` rounds of: roll the policy out on the plant from the CL training
# windows' starts, let the synthetic human label every visited state, aggregate, retrain (BC).
# Sizes: budget.dagger_{iterations,epochs,steps,windows}. docs/algorithms.md, DAgger.
stages:
  bc: {_target_: mpcil.algos.BehaviouralCloning}
  dagger:
    _target_: mpcil.algos.DAgger
    beta0: 0.0                # P(human drives a step) in iteration 1 (0: the policy alone)
    beta_decay: 0.5           # beta_i = beta0 * beta_decay^(i-1)
    driver: ${oc.select:demos.driver,null}   # the labeller is the demonstrations' driver
