# Staged: the stages run in order, each warm-starting the next (paper sec. 4.5).
stages:
  bc: {_target_: mpcil.algos.BehaviouralCloning}
  sc:
    _target_: mpcil.algos.StateCloning
    model: ${model}           # the car of f whose Jacobians SC uses (top-level `model`)
