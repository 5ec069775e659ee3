"""``python -m mpcil.bench``: the benchmarks of the MPC backends, the plants and the closed-loop
step (docs/benchmarks.md).

May import: every library layer; nothing imports it.
"""
