# @package _global_
# Sensitivity factor (docs/findings.md, docs/choices.md): the pacejka plant with the steering rate
# limit mpcil had until 2026-12-15 (0.8 rad/s at the road wheel, which the paper does not state);
# the lag is kept. The same calibrated driver drives it, so the demonstrations change too.
condition: rate_limit
plant:
  steer_rate_limit: 0.8
demos:
  calibration: pacejka
