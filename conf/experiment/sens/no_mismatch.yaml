# @package _global_
# Sensitivity factor (docs/findings.md, docs/choices.md): the nominal pacejka car, whose linear
# yaw-rate gain is within 0.2 % of the MPC model f's (no model mismatch where the car drives).
# The same calibrated driver drives it, so the demonstrations change too.
condition: no_mismatch
plant:
  yaw_gain_mismatch: 0.0
demos:
  calibration: pacejka
