# @package _global_
# Sensitivity factor (docs/findings.md): the CommonRoad multi-body plant (mpcil[plants]), the
# closest public analogue of the paper's 15-DOF car, for learning and for the demonstrations.
defaults:
  - override /plant: commonroad

condition: commonroad
