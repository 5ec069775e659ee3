# plant=kinematic (package mpcil-kinematic-plant): kinematic single-track car in Frenet
# coordinates behind a first-order steering actuator; no tyre slip, so valid well below the
# tyres' limit. Equations: mpcil_kinematic_plant/plant.py. Every key below is a keyword argument
# of KinematicPlant (override with e.g. plant.steer_lag=0.12).
_target_: mpcil_kinematic_plant.KinematicPlant
wheelbase: 2.648          # m, front to rear axle (the pacejka plant's C-segment car)
lr: 1.578                 # m, CoG to rear axle
steer_lag: 0.08           # s, first-order time constant of the steering actuator
steer_rate_limit: null    # rad/s at the road wheel; null: no limit (the paper states none)
max_wheel_angle: 0.6      # rad, the command is clipped to +-max_wheel_angle
steering_ratio: 15.5      # steering-wheel / road-wheel angle (for the SRR metric)
substep: 0.01             # s, largest RK4 substep inside one 0.1 s plant step
