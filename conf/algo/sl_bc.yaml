# Staged: the stages run in order, each warm-starting the next (paper sec. 4.5).
stages:
  sl: {_target_: mpcil.algos.SupervisedLearning, weight_d: 1.0, weight_phi: 1.0}
  bc: {_target_: mpcil.algos.BehaviouralCloning}
