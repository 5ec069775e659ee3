# Closed-loop state cloning: BPTT on the plant with the model's Jacobians
# (paper sec. 3.4, eq. 4 [eq:bptt]).
stages:
  sc:
    _target_: mpcil.algos.StateCloning
    model: ${model}           # the car of f whose Jacobians SC uses (top-level `model`)
