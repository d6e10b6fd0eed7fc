# Beyond the paper: the contour term's settings with the fewest failure frames measured on
# the recorded four-camera suite (docs/estimation.md, "The contour term"; fewer still with
# configs/estimator_arms.yaml, which adds arm recombination): the intersection over union
# instead of eq. 5, with the outlines' contour term mixed in. 7.8% failure frames with
# posture every 4th frame and 8.1% on every frame, against the paper's defaults' 14.6%
# and 12.6%; a candidate view costs about 1.6 times as much (bench row a).
#
#   vfs estimate ... --config configs/estimator_outlines.yaml
#   vfs evaluate-suite --work W --config configs/estimator_outlines.yaml
#
# Everything not named here keeps its default (configs/estimator.yaml).
search:
  similarity: iou
  contour_weight: 0.5
  contour_px: 8
