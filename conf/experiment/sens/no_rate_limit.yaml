# @package _global_
# Sensitivity factor (docs/findings.md): the pacejka plant without its steering rate limit
# (0.8 rad/s at the road wheel, a limit the paper does not state); the actuator lag is kept.
# Changes the demonstrations too (the human drives the same plant).
condition: no_rate_limit
plant:
  steer_rate_limit: null
