# A 10-second, 2-camera clip inside area 0 (cam0 + cam1): walk in, pose, turn, walk back.
name: pair0_short
seed: 3
duration_s: 10.0
body: {gender: 0.0, age: 0.5, muscle: 0.5, weight: 0.5, height: 0.5, proportions: 0.5}
motion:
  procedural:
    start: [1.5, 0.3]
    steps:
      - {walk_to: [1.5, 2.4]}
      - {pose: hand_on_hip, hold_s: 1.5}
      - {turn_deg: 180}
      - {walk_to: [1.4, 0.6]}
      - {pose: weight_shift, hold_s: 1.5}
stage: {pairs: [0]}
realism: {shadows: true, noise_sigma: 2.0, flicker: 0.02}
