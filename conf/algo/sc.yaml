# Closed-loop state cloning: BPTT on the plant with the model's Jacobians (paper sec. 3.4, eq. 6).
stages:
  sc:
    _target_: mpcil.algos.StateCloning
    model: ${model}           # the car of f whose Jacobians SC uses (top-level `model`)
