# A road of the paper road's family drawn from a seed (docs/track.md): radii, arcs, clothoids and
# straights drawn as the paper road's, each curve's direction drawn. mpcil.core.track.Track.generated.
_target_: mpcil.core.track.Track.generated
seed: 1                           # the draw (seed 0 with these ranges: the paper road's curves, other directions)
curves: 7                         # number of curves
kappa_min: 0.001                  # 1/m, smallest curvature magnitude of an arc (radius 1000 m)
kappa_max: 0.0030303030303030303  # 1/m, largest curvature magnitude of an arc (1/330: radius 330 m)
arc_min: 25.0                     # m, shortest constant-curvature arc
arc_max: 80.0                     # m, longest arc
clothoid_min: 35.0                # m, shortest clothoid (entry = exit of a curve)
clothoid_max: 60.0                # m, longest clothoid
straight_spread: 0.4              # straights share the rest of the length in proportions 1 +- this
length: 1200.0                    # m, total length
lane_width: 3.5                   # m, lane width w
