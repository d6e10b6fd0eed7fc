# Recorded motion for the estimator's BVH row (issue 3): 2.4 s of the Bandai-Namco "walk
# normal" recording, then the first 3.6 s of "bow feminine" (CC BY-NC 4.0, test use only;
# the data lie outside the repository, in ../shared/data/mocap). Its dictionary is built
# from the other frames of these two files plus all other shared recordings:
#   vfs dictionary build --bvh .../dataset-1_walk_normal_001.bvh@2.4: \
#     --bvh .../dataset-1_bow_feminine_001.bvh@3.6: --bvh <every other shared file> ...
name: bvh_walk_bow_split
seed: 6
body: {gender: 0.0, age: 0.5, muscle: 0.5, weight: 0.5, height: 0.5, proportions: 0.5}
motion:
  bvh:
    segments:
      - {path: ../../../shared/data/mocap/bandai-namco-1/dataset-1_walk_normal_001.bvh, end_s: 2.4}
      - {path: ../../../shared/data/mocap/bandai-namco-1/dataset-1_bow_feminine_001.bvh, end_s: 3.6}
    start: [1.5, 0.2]
stage: {pairs: [0]}
