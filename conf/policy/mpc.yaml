# MPC with learnable objective theta = (log W_d, log W_phi, log W_u, d_bar) (paper sec. 4.5).
defaults:
  - /mpc@mpc: paper
  - _self_
_target_: mpcil.policies.MPCPolicy
action: ${action.name}
d_la: ${lookahead.d_la}    # m, look-ahead; horizon N = round(d_la / (v_x dt))
backend: qp                # qp (batched differentiable QP) | casadi (implicit-gradient NLP)
lr: 1.0e-2                 # Adam learning rate of theta (paper sec. 4.5)
