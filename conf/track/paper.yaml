# The paper's road (docs/track.md): 7 curves of radii 330-1000 m joined by clothoids and straights.
# mpcil.core.track.Track.paper: the draw of seed 0 is the road of Table 1.
_target_: mpcil.core.track.Track.paper
seed: 0              # the curves' draw (seed 0: the road of Table 1)
length: 1200.0       # m, total length (the paper: 1200)
lane_width: 3.5      # m, lane width w (lane constraint |d| <= w/2)
