# CommonRoad multi-body model (extra mpcil[plants]) behind a steering servo and a PI speed loop
# (docs/plants.md). Its steering rate limit is the package's own vehicle parameter.
_target_: mpcil.plants.commonroad.CommonRoadPlant
vehicle: ford_escort      # ford_escort | bmw_320i | vw_vanagon
steer_lag: 0.05           # s, first-order time constant of the steering servo
speed_gains: [2.0, 1.0]   # (k_p 1/s, k_i 1/s^2) of the PI speed loop
substep: 0.005            # s, largest RK4 substep (at most 0.005: the MB model is stiff)
steering_ratio: 15.0      # steering-wheel / road-wheel angle (SRR only)
tyre_offsets: false       # keep the package's p_hy1, p_vy1 tyre offsets
threads: 2                # threads a batch is split over (same results; 1 in two-job sweeps)
simd: true                # 4 samples per AVX2 instruction, libmvec (last-bit differences; docs/plants.md)
