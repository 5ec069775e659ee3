# The MPC model f itself as the simulator (no model mismatch; for tests): linear tyres, RK4 at
# dt = 0.1 s. Its car is the MPC model's (the top-level `model` node), so plant=bicycle equals f.
_target_: mpcil.plants.BicyclePlant
params: ${model}
