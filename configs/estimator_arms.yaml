# Beyond the paper (docs/estimation.md, "Beyond the dictionary"; fewer failure frames still
# with configs/estimator_blend.yaml, which adds blending): the settings of
# configs/estimator_outlines.yaml (the intersection over union with the outlines' contour
# term) plus arm recombination: after the search, each arm of the winner is tried with the
# same arm of the 30 best-scoring other local candidates (estimator/limbs.py). 6.8% failure
# frames with posture every 4th frame and 6.0% on every frame, against the outlines'
# file's 7.8% and 8.1% and the paper's defaults' 14.6% and 12.6%.
#
#   vfs estimate ... --config configs/estimator_arms.yaml
#   vfs evaluate-suite --work W --config configs/estimator_arms.yaml
#
# Everything not named here keeps its default (configs/estimator.yaml).
search:
  similarity: iou
  contour_weight: 0.5
  contour_px: 8
  arm_donors: 30
