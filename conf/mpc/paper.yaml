# The MPC problem of paper sec. 4.3 (mpcil.mpc.MPCProblem) and its backends' options. Selected by
# the MPC policies as policy.mpc (override keys as policy.mpc.lane_penalty_l1=50, ...).
lane_penalty_l1: 100.0     # rho_1: exact L1 penalty on the lane slack (1/m)
lane_penalty_l2: 100.0     # rho_2: quadratic penalty on the lane slack (1/m^2), keeps it unique
horizon_rounding: round    # N = round(d_la / (v_x dt)) (paper); ceil | floor for other readings
vehicle: ${model}          # the model f's car (top-level `model` node)
limits:                    # hard boxes |x_k| <= x_max, |u_k| <= u_max ("physical limits")
  delta: 0.5               # rad, road-wheel angle
  delta_rate: 0.6          # rad/s, road-wheel steering rate
  beta: 0.25               # rad, side-slip angle
  yaw_rate: 1.0            # rad/s
  phi: 0.8                 # rad, heading error
qp:                        # batched condensed QP (docs/mpc.md)
  engine: auto             # auto | c | torch
  threads: 2               # threads over the batch (C engine)
  max_iter: 40             # interior-point iterations
  tol: 1.0e-9              # residual tolerance
  tol_gap: 1.0e-11         # complementarity tolerance
  table_step: 0.25         # m, step of the curvature table of the linearisation
casadi:                    # nonlinear SQP with implicit KKT gradients (docs/mpc_casadi.md)
  tol: 1.0e-8              # SQP defects and reduced gradient at convergence
  max_iter: 20             # SQP iterations
  qp_tol: null             # interior-point tolerance; null: tol / 100
  qp_max_iter: 60          # interior-point iterations per QP
  threads: 2               # threads over the batch (C engine)
  codegen: true            # compiled C engine (false: interpreted IPOPT + numpy KKT)
  warm_start: true         # start from the previous solution shifted by one step
  sigma_cap: 1.0e9         # cap on lambda / t in the backward KKT (active constraints)
  cache_dir: null          # compiled libraries; null: $MPCIL_CACHE or ~/.cache/mpcil
cvxpylayers: {}            # reference QP through cvxpylayers (tests only)
