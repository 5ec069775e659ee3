# Staged: the stages run in order, each warm-starting the next (paper sec. 4.5).
stages:
  sl: {_target_: mpcil.algos.SupervisedLearning, weight_d: 1.0, weight_phi: 1.0}
  sc:
    _target_: mpcil.algos.StateCloning
    model: ${model}           # the car of f whose Jacobians SC uses (top-level `model`)
