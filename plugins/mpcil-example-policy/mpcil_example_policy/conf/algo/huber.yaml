# Open-loop behavioural cloning with the Huber loss (mpcil-example-policy).
stages:
  huber:
    _target_: mpcil_example_policy.HuberBC
    delta: 0.01               # rad (rad/s for delta_rate): quadratic below, linear above
