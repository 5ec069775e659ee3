# @package _global_
# Sensitivity factor (docs/findings.md): a synthetic human whose curve cutting is planned over
# 4 s = 55.6 m of road at 50 km/h (calibrated: 2 s = 27.8 m, inside the policy's 30 m of
# curvature features), so that its mean path is no longer a function of the NN's inputs.
# The driver is not recalibrated: the Human row reports what this driver does.
condition: long_preview
demos:
  driver:
    cut_preview: 4.0
