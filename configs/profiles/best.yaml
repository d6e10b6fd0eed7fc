# Profile "best": the settings with the fewest failure frames measured on the recorded
# suite (docs/results.md has the figures; docs/estimation.md, "Beyond the dictionary",
# says how each step works). Beyond the paper: the intersection over union with the
# outlines' contour term, then after the search the winner blended (every joint and the
# heading slerped part of the way towards each of the best other local candidates) and its
# arms recombined with those of the best other candidates. A posture frame costs several
# times the paper profile's.
#   vfs estimate ... --profile best
# Everything not named here keeps its default (configs/profiles/paper.yaml).
profile:
  version: 1
  description: "fewest failure frames measured: IoU with the contour term, blending and arm recombination"
search:
  similarity: iou
  contour_weight: 0.5
  contour_px: 8
beyond:
  blend_candidates: 5
  blend_fractions: [0.25, 0.5, 0.75]
  arm_donors: 30
