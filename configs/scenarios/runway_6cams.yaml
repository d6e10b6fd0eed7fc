# The whole runway (issue 32): three camera areas along 10 m, one pair each, six cameras at
# 100 fps, as on the paper's stage. She walks the length of the runway, poses twice, turns
# and walks back (the default runway choreography), so the fit hands her over at each area
# boundary on the way out and again on the way back. `make bench-cluster` renders it once
# into the cache.
name: runway_6cams
seed: 11
body: {gender: 0.0, age: 0.5, muscle: 0.5, weight: 0.5, height: 0.5, proportions: 0.5}
motion:
  procedural: {start: [1.5, 0.4]}
stage: {pairs: [0, 1, 2]}
realism: {shadows: true, noise_sigma: 2.0, flicker: 0.02}
