# Default black box (docs/plants.md): a dynamic single-track car with magic-formula tyres, lateral
# load transfer, a steering actuator (first-order lag steer_lag, rate limit steer_rate_limit at the
# road wheel) and RK4 substeps. Every field is mpcil.plants.pacejka.PacejkaParams's (SI units).
_target_: mpcil.plants.PacejkaPlant
mass: 1365.0  # kg
yaw_inertia: 2250.0  # kg m^2
lf: 1.07  # CoG to front axle (m); wheelbase 2.648 m
lr: 1.578  # CoG to rear axle (m)
cog_height: 0.54  # m
track_front: 1.56  # m
track_rear: 1.55  # m
front_roll_share: 0.7  # share of the lateral load transfer taken by the front axle
roll_lag: 0.1  # s, time constant of the load transfer (roll mode)
gravity: 9.81
nominal_load: 4000.0  # Fz0 (N)
mu: 0.9  # p_Dy1, peak friction at Fz0
mu_load_sensitivity: -0.2  # p_Dy2
shape_c: 1.3  # C
curvature_e: 0.0  # E
stiffness_front: 14.0  # p_Ky1, front axle (effective)
stiffness_rear: 22.0  # p_Ky1, rear axle (effective)
stiffness_load: 2.0  # p_Ky2
steering_ratio: 15.5  # steering-wheel angle / road-wheel angle
steer_lag: 0.08  # s, first-order time constant
steer_rate_limit: null  # rad/s at the road wheel (0.8: about 710 deg/s at the steering wheel, the first Table 1); null: none (the paper states no limit)
max_wheel_angle: 0.6  # rad
yaw_gain_mismatch: 0.1  # relative loss of linear yaw-rate gain vs the nominal car (front axle softer); 0.0: none (the first Table 1)
substep: 0.01  # s, largest RK4 substep inside one plant step
threads: 1  # threads a batch's RK4 substeps are split over (same results); 2 pays only with a free core (docs/plants.md)
