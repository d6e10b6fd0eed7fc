# The benchmark suite: 3 subjects x 4 scenarios x 2 sequences, each a 6-second
# 4-camera clip in camera area 0 at 100 fps with the default realism (texture, clutter,
# shading, shadows, noise, flicker). Four cameras as in the paper's experiments (section 5,
# Fig. 4: two pairs, one behind the area and one ahead of it looking back; position from
# the tracking ones, posture from all four); `vfs evaluate-suite --two-cameras` runs the
# pair alone. A subject's dictionary is built from procedural
# variations of all four choreographies (other gaits, other pose amplitudes, jittered
# angles, other seeds): never the frames it is tested on.
name: runway
sequence_s: 6.0
sequences: 2
stage: {pairs: [0], facing_pairs: true}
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
  # Recorded suite: vary the sequence as performed, its cross-fades between recordings
  # included, as a rehearsal of the show would hold them (the paper's dictionary came from
  # the performer's own earlier capture); `parts` varies only the recordings' time ranges,
  # so no dictionary recording holds a cross-fade (docs/estimation.md, "The cross-fades").
  varied: performance
# The varied-copies protocol (`vfs evaluate-suite --protocol varied-copies`; the default before
# the take-held-out one, kept to compare with the figures before it), used with the shared
# motion-capture folder; without --protocol it runs when the rehearsal takes are missing
# (and without both, the procedural scenarios above: `--protocol procedural`). Every
# sequence is a chain of time ranges of real recordings, each continuing where and in the
# heading the previous one ended (cross-faded over blend_s); seq0 uses the "feminine"
# recordings, seq1 the "normal" ones. The dictionary of each tested sequence is built from
# every shared recording with that sequence's frames cut out, plus `variations` varied
# performances of the sequence (dictionary.varied, above): never the frames it is tested
# on. Times in seconds of the source recording; turn_deg turns a segment relative to the
# heading the previous one ended with.
recorded:
  mocap_dir: ../../shared/data/mocap  # relative to this file
  blend_s: 0.5
  scenarios:
    M1:  # straight walk, bow, walk backwards, guiding gesture
      - start: [1.5, 0.3]
        segments:
          - {path: bandai-namco-1/dataset-1_walk_feminine_001.bvh, start_s: 0.5, end_s: 2.3}
          - {path: bandai-namco-1/dataset-1_bow_feminine_001.bvh, start_s: 1.0, end_s: 3.6}
          - {path: bandai-namco-1/dataset-1_walk-back_feminine_001.bvh, start_s: 0.5, end_s: 2.0}
          - {path: bandai-namco-1/dataset-1_guide_feminine_001.bvh, start_s: 0.3, end_s: 2.3}
      - start: [1.5, 0.3]
        segments:
          - {path: bandai-namco-1/dataset-1_walk_normal_001.bvh, start_s: 0.3, end_s: 1.8}
          - {path: bandai-namco-1/dataset-1_bow_normal_001.bvh, start_s: 1.0, end_s: 3.6}
          - {path: bandai-namco-1/dataset-1_walk-back_normal_001.bvh, start_s: 0.0, end_s: 1.0}
          - {path: bandai-namco-1/dataset-1_guide_normal_001.bvh, start_s: 0.0, end_s: 2.6}
    M2:  # diagonal walk, guiding gesture, turn right and walk on, bow
      - start: [0.8, 0.4]
        yaw_deg: 35
        segments:
          - {path: bandai-namco-1/dataset-1_walk_feminine_001.bvh, start_s: 3.0, end_s: 4.5}
          - {path: bandai-namco-1/dataset-1_guide_feminine_001.bvh, start_s: 4.6, end_s: 7.4}
          - {path: bandai-namco-1/dataset-1_walk_feminine_001.bvh, start_s: 5.0, end_s: 6.3, turn_deg: -70}
          - {path: bandai-namco-1/dataset-1_bow_feminine_001.bvh, start_s: 0.8, end_s: 3.4}
      - start: [0.8, 0.4]
        yaw_deg: 35
        segments:
          - {path: bandai-namco-1/dataset-1_walk_normal_001.bvh, start_s: 2.2, end_s: 3.4}
          - {path: bandai-namco-1/dataset-1_guide_normal_001.bvh, start_s: 0.0, end_s: 2.6}
          - {path: bandai-namco-1/dataset-1_walk_normal_001.bvh, start_s: 3.6, end_s: 4.8, turn_deg: -70}
          - {path: bandai-namco-1/dataset-1_bow_normal_001.bvh, start_s: 0.8, end_s: 3.4}
    M3:  # walk across the stage, right hand raised and lowered (or a guide), turn and walk up, bow
      - start: [0.5, 0.9]
        segments:
          - {path: bandai-namco-1/dataset-1_walk-left_feminine_001.bvh, start_s: 0.5, end_s: 2.0}
          - {path: bandai-namco-1/dataset-1_bow_feminine_001.bvh, start_s: 3.6, end_s: 5.8}
          - {path: bandai-namco-1/dataset-1_walk-right_feminine_001.bvh, start_s: 0.5, end_s: 2.0, turn_deg: -80}
          - {path: bandai-namco-1/dataset-1_bow_feminine_001.bvh, start_s: 1.0, end_s: 3.2}
      - start: [0.5, 0.9]
        segments:
          - {path: bandai-namco-1/dataset-1_walk-left_normal_001.bvh, start_s: 0.3, end_s: 1.6}
          - {path: bandai-namco-1/dataset-1_guide_normal_001.bvh, start_s: 0.0, end_s: 2.6}
          - {path: bandai-namco-1/dataset-1_walk-right_normal_001.bvh, start_s: 0.3, end_s: 1.6, turn_deg: -80}
          - {path: bandai-namco-1/dataset-1_bow_normal_001.bvh, start_s: 1.0, end_s: 3.2}
    M4:  # another performer (CMU): start, walk with a turn, then a guiding gesture and a bow
      - start: [1.2, 0.6]
        segments:
          - {path: cmu/131_01.bvh, start_s: 0.5, end_s: 3.8}
          - {path: bandai-namco-1/dataset-1_guide_feminine_001.bvh, start_s: 0.3, end_s: 2.3}
          - {path: bandai-namco-1/dataset-1_bow_normal_001.bvh, start_s: 1.0, end_s: 3.2}
      - start: [1.5, 0.3]
        segments:
          - {path: cmu/131_02.bvh, start_s: 3.5, end_s: 6.5}
          - {path: bandai-namco-1/dataset-1_bow_feminine_001.bvh, start_s: 1.0, end_s: 3.4}
          - {path: bandai-namco-1/dataset-1_guide_normal_001.bvh, start_s: 0.0, end_s: 2.2}

# The take-held-out protocol (`vfs evaluate-suite`'s default when the shared rehearsal takes
# exist; app/held_out.py): one performer's takes of nine contents. Takes 001-008 are the
# rehearsals, 009-012 the show. Every sequence chains time ranges of show takes, each
# continuing where and in the heading the previous one ended (cross-faded over blend_s);
# every subject's dictionary is built from the rehearsal takes of all the contents her
# sequences perform, and from nothing else (the other shared recordings are not added, so
# the dictionary holds only what a crew would record for this choreography). No take is in
# both. Times in seconds of the take; yaw_deg turns the first take so that she walks up the
# stage (+z); every path stays inside camera area 0.
held_out:
  takes_dir: ../../shared/data/rehearsals/bandai-namco-2-normal  # relative to this file
  file_pattern: "dataset-2_{content}_normal_{take:03d}.bvh"
  rehearsal_takes: [1, 8]
  show_takes: [9, 12]
  blend_s: 0.5
  scenarios:
    M1:  # walk in, both hands up, walk on, wave
      - start: [1.5, 0.3]
        segments:
          - {content: walk, take: 9, start_s: 1.0, end_s: 2.4}
          - {content: raise-up-both-hands, take: 9}
          - {content: walk, take: 11, start_s: 3.0, end_s: 4.0}
          - {content: wave-right-hand, take: 11, start_s: 1.0, end_s: 4.5}
      - start: [1.4, 0.3]
        yaw_deg: 180
        segments:
          - {content: walk, take: 10, start_s: 1.0, end_s: 2.4}
          - {content: raise-up-left-hand, take: 10}
          - {content: walk, take: 12, start_s: 3.0, end_s: 4.0}
          - {content: wave-left-hand, take: 9, start_s: 1.0, end_s: 4.5}
    M2:  # walk with a left turn, a hand up, wave both hands
      - start: [0.6, 0.3]
        yaw_deg: -81
        segments:
          - {content: walk-turn-left, take: 9, start_s: 1.0, end_s: 4.0}
          - {content: raise-up-right-hand, take: 11}
          - {content: wave-both-hands, take: 10, start_s: 1.0, end_s: 3.5}
      - start: [0.6, 0.3]
        yaw_deg: -90
        segments:
          - {content: walk-turn-left, take: 12, start_s: 1.0, end_s: 4.0}
          - {content: raise-up-both-hands, take: 11}
          - {content: wave-right-hand, take: 10, start_s: 1.5, end_s: 4.0}
    M3:  # walk with a right turn, wave, a hand up
      - start: [2.4, 0.3]
        segments:
          - {content: walk-turn-right, take: 10, start_s: 1.0, end_s: 4.0}
          - {content: wave-left-hand, take: 11, start_s: 1.0, end_s: 3.5}
          - {content: raise-up-left-hand, take: 12}
      - start: [2.4, 0.3]
        segments:
          - {content: walk-turn-right, take: 11, start_s: 1.5, end_s: 4.5}
          - {content: wave-both-hands, take: 12, start_s: 1.0, end_s: 3.5}
          - {content: raise-up-right-hand, take: 9}
    M4:  # wave, then walk and turn, then a hand up
      - start: [0.6, 0.6]
        segments:
          - {content: wave-both-hands, take: 9, start_s: 0.5, end_s: 3.0}
          - {content: walk-turn-left, take: 11, start_s: 1.5, end_s: 4.0}
          - {content: raise-up-left-hand, take: 11}
      - start: [2.4, 0.6]
        segments:
          - {content: raise-up-both-hands, take: 12}
          - {content: walk-turn-right, take: 9, start_s: 1.5, end_s: 4.0}
          - {content: wave-right-hand, take: 12, start_s: 1.0, end_s: 3.5}
