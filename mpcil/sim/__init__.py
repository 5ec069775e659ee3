"""The closed loop: a policy driving a plant along the road, plain or differentiable (paper sec.
3.4 and 4.4), with the policies' compiled fast paths.

May import: :mod:`mpcil.policies`, :mod:`mpcil.plants`, :mod:`mpcil.mpc`, :mod:`mpcil.core`,
:mod:`mpcil.native`.
"""
