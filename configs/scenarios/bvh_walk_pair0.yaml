# A 2-camera clip in area 0 driven by a recorded walk (Bandai-Namco dataset 1, CC BY-NC 4.0,
# test use only): 2.4 s of walking, then a bow where she stopped (the cut between the two
# recordings is a jump in posture). The data lie outside the repository, in ../shared/data/mocap.
name: bvh_walk_pair0
seed: 5
body: {gender: 0.0, age: 0.5, muscle: 0.5, weight: 0.5, height: 0.5, proportions: 0.5}
motion:
  bvh:
    segments:
      - {path: ../../../shared/data/mocap/bandai-namco-1/dataset-1_walk_normal_001.bvh, end_s: 2.4}
      - {path: ../../../shared/data/mocap/bandai-namco-1/dataset-1_bow_feminine_001.bvh}
    start: [1.5, 0.2]
    yaw_deg: 0.0
stage: {pairs: [0]}
