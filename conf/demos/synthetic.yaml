# The calibrated synthetic human driver (docs/human.md) drives the plant; laps cached under $MPCIL_CACHE.
_target_: mpcil.demos.SyntheticDemos
n_laps: 10                # the paper's 10 laps
seed: 0                   # the driver's seed: the same laps for every row and training seed
# Which calibration of mpcil/resources/human_params.json the driver starts from (docs/human.md).
# null: the one made on this plant with exactly these plant parameters, else the plant's own
# entry, with a one-line warning naming the plant parameters that differ. An entry's key, e.g.
# pacejka@rate-limited (seed 0, plant with steer_rate_limit 0.8, yaw_gain_mismatch 0: the first
# Table 1), picks it explicitly.
calibration: null
# The driver (docs/human.md). This mapping: the default family, the two-level Donges driver, with
# its parameters (mpcil.human.DriverParams, SI units, road-wheel rad); null: the value calibrated
# on this plant (mpcil/resources/human_params.json; docs/human.md lists them), e.g.
# demos.driver.delay=0.25 changes one and keeps the calibrated rest. A family's name instead
# picks that family with its calibrated parameters: demos.driver=two_point (the two-point visual
# control driver, Salvucci & Gray 2004; its parameters: demos.two_point) or demos.driver=donges.
driver:
  far_time: null          # s, preview window of the path curvature steered open loop
  delay: null             # s, 0.15-0.25
  tau_nm: null            # s, first-order neuromuscular lag
  acc_gain: null          # 1/(m s): evidence accumulation rate per m of predicted lateral error
  acc_noise: null         # 1/sqrt(s): accumulator noise; the decision threshold is 1
  acc_leak: null          # 1/s: accumulator leak (errors below leak/gain are tolerated)
  refractory: null        # s, accumulator held at 0 after a decision
  anticipation: null      # s, prediction horizon beyond the delay (internal model of the car)
  correction_gain: null   # share of the predicted error a correction removes
  pulse_duration: null    # s, heading pulse (raised cosine of the wheel angle)
  lateral_pulse: null     # s, lateral pulse (zero-area wheel-angle doublet)
  motor_noise: null       # relative std of a pulse's amplitude (signal-dependent noise)
  offset_mean: null       # m, preferred offset (negative = right of the centreline)
  offset_std: null        # m, spread of the per-lap preferred offset
  cut_gain: null          # m per m/s^2 of curve lateral acceleration v^2 kappa: curve cutting
  cut_preview: null       # s, curvature window ahead over which cutting is planned
  wander_std: null        # m, stationary std of the slow drift of the preferred position
  wander_tau: null        # s, time constant of that drift (Ornstein-Uhlenbeck)
  edge_margin: null       # m, the preferred position stays this far inside the lane line
# The two-point driver's parameters (demos.driver=two_point; mpcil.human.two_point_params,
# SI units, road-wheel rad); null: the value calibrated on this plant (docs/human.md).
two_point:
  k_far: null             # rad/rad: steering per change of the far point's visual angle
  k_near: null            # rad/rad: steering per change of the near point's visual angle
  k_int: null             # 1/s: steering rate per rad of the near point's visual angle
  far_time: null          # s, time headway of the far point (at the preferred position)
  near_distance: null     # m, distance of the near point ahead
  update_interval: null   # s, mean time between control updates (intermittent control)
  update_cv: null         # coefficient of variation of that interval (gamma distributed; 0: regular)
  motor_noise: null       # relative std of an update's steering change (signal-dependent noise)
  steer_noise: null       # rad, std of the error of the held steering (drawn at each update)
  delay: null             # s, perception-action delay
  tau_nm: null            # s, first-order neuromuscular lag
  offset_mean: null       # m, preferred offset (negative = right of the centreline)
  offset_std: null        # m, spread of the per-lap preferred offset
  wander_std: null        # m, stationary std of the slow drift of the preferred position
  wander_tau: null        # s, time constant of that drift (Ornstein-Uhlenbeck)
  edge_margin: null       # m, the preferred position stays this far inside the lane line
