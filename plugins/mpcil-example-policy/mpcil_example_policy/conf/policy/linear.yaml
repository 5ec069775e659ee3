# Linear state-feedback steering law u = -(k_d d + k_phi phi) with learnable gains (mpcil-example-policy).
_target_: mpcil_example_policy.LinearFeedback
action: ${action.name}     # delta only: the law is a steering angle
k_d: 0.05                  # rad/m, initial gain on the lateral deviation
k_phi: 0.5                 # rad/rad, initial gain on the heading error
lr: 1.0e-2                 # Adam learning rate of the gains
