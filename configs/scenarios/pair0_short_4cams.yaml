# The demo's 10-second clip seen by four cameras (`vfs demo --cameras 4`): area 0's pair
# (cam0, cam1) and the pair ahead of it looking back (cam6, cam7), the arrangement of the
# paper's four-camera experiments. Position from the tracking pair, posture from all four.
name: pair0_short_4cams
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
stage: {pairs: [0], facing_pairs: true}
realism: {shadows: true, noise_sigma: 2.0, flicker: 0.02}
