# Feed-forward NN baseline (paper sec. 4.5): chi (9 features) -> 64-32-16 ReLU -> steering angle.
_target_: mpcil.policies.NNPolicy
action: ${action.name}     # delta only: the NN outputs the steering angle
seed: ${seed}              # initialisation seed
lr: 1.0e-4                 # Adam learning rate (paper sec. 4.5)
hidden: [64, 32, 16]       # hidden layer sizes (paper)
