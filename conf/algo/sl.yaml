# Open-loop supervised learning of the NN setpoints on the human pose at t + N (paper sec. 4.5).
stages:
  sl: {_target_: mpcil.algos.SupervisedLearning, weight_d: 1.0, weight_phi: 1.0}
