# A short piece of the whole runway (issue 32) for tests: the same six cameras, and a walk
# from area 0 into area 1 across their boundary (z = 10/3 m), so that the fit hands her over
# from one pair to the next. Short, because tests render it on every clean machine.
name: runway_6cams_handover
seed: 12
duration_s: 1.4
background_s: 0.3
body: {gender: 0.0, age: 0.5, muscle: 0.5, weight: 0.5, height: 0.5, proportions: 0.5}
motion:
  procedural:
    start: [1.5, 2.5]
    steps:
      - {walk_to: [1.5, 4.3]}
stage: {pairs: [0, 1, 2]}
realism: {shadows: true, noise_sigma: 2.0, flicker: 0.02}
