# Hierarchical NN-MPC (paper sec. 3.3): the NN maps chi to MPC setpoints (d_bar_t, phi_bar_t).
defaults:
  - /mpc@mpc: paper
  - _self_
_target_: mpcil.policies.NNMPCPolicy
action: ${action.name}
d_la: ${lookahead.d_la}    # m, look-ahead; horizon N = round(d_la / (v_x dt))
seed: ${seed}              # initialisation seed of the setpoint network
backend: qp                # qp | casadi
lr: 1.0e-4                 # Adam learning rate of the setpoint network (paper sec. 4.5)
mpc_lr: 1.0e-2             # learning rate of log W_u (learned in SC only, paper sec. 4.5)
hidden: [64, 32, 16]       # hidden layer sizes (paper)
