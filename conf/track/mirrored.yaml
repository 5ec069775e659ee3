# The paper's road mirrored left-right (docs/track.md): every curvature negated, lengths kept.
# mpcil.core.track.Track.mirrored: Track.paper(seed, length, lane_width).mirror().
_target_: mpcil.core.track.Track.mirrored
seed: 0              # the paper road's draw
length: 1200.0       # m, total length
lane_width: 3.5      # m, lane width w
