# The benchmark suite (issue 3): 3 subjects x 4 scenarios x 2 sequences, each a 6-second
# 2-camera clip in camera area 0 at 100 fps with the default realism (texture, clutter,
# shading, shadows, noise, flicker). A subject's dictionary is built from procedural
# variations of all four choreographies (other gaits, other pose amplitudes, jittered
# angles, other seeds): never the frames it is tested on.
name: runway
sequence_s: 6.0
sequences: 2
stage: {pairs: [0]}
realism: {}
subjects:
  S: {gender: 0.0, age: 0.5, muscle: 0.5, weight: 0.5, height: 0.5, proportions: 0.5}
  H: {gender: 0.25, age: 0.4, muscle: 0.6, weight: 0.35, height: 0.85, proportions: 0.7}
  N: {gender: 0.0, age: 0.6, muscle: 0.4, weight: 0.75, height: 0.25, proportions: 0.4}
scenarios:
  M1:  # walk, pose, walk on, pose, turn
    start: [1.5, 0.3]
    steps:
      - {walk_to: [1.5, 1.3]}
      - {pose: hand_on_hip, hold_s: 1.0}
      - {walk_to: [1.5, 2.4]}
      - {pose: weight_shift, hold_s: 1.0}
      - {turn_deg: 180}
  M2:  # diagonal route, arm raised, then a look to the side
    start: [0.8, 0.3]
    steps:
      - {walk_to: [1.8, 1.5]}
      - {pose: arm_raised, hold_s: 1.0}
      - {walk_to: [2.0, 2.6]}
      - {pose: look_side, hold_s: 1.2}
  M3:  # walk, bow, turn back, hands on hips
    start: [1.5, 0.4]
    steps:
      - {walk_to: [1.5, 1.8]}
      - {pose: bow, hold_s: 1.0}
      - {turn_deg: 180}
      - {walk_to: [1.4, 1.0]}
      - {pose: hands_on_hips, hold_s: 1.0}
  M4:  # walk across, quarter turns, two poses
    start: [0.6, 1.2]
    steps:
      - {walk_to: [2.2, 1.6]}
      - {pose: weight_shift, hold_s: 1.0}
      - {walk_to: [1.6, 2.7]}
      - {pose: hand_on_hip, hold_s: 1.2}
dictionary:
  variations: 3
  fps: 60.0
  threshold_deg: 7.0
  pose_gain: [0.85, 1.15]
  pose_jitter_deg: 3.0
