"""The paper's world, with no learning in it: the road (sec. 4.1), the vehicle constants and the
MPC's model f (sec. 4.2, eq. 5), a recorded drive (:class:`~mpcil.core.trajectory.Trajectory`) and
the policies' features chi (sec. 4.5) with their compiled form.

May import: :mod:`mpcil.native` (compiled CasADi functions and the C build cache).
"""
