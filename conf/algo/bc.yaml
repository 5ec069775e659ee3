# Open-loop behavioural cloning: L2 between policy and human actions (paper sec. 3.4, 4.5).
stages:
  bc: {_target_: mpcil.algos.BehaviouralCloning}
