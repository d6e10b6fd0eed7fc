# Profile "best": the settings with the fewest failure frames measured on the recorded
# suite (docs/results.md has the figures; docs/estimation.md, "Beyond the dictionary",
# says how each step works). Beyond the paper: the show's first posture searched over the
# whole dictionary (she may walk in, not stand still); the intersection over union with the
# outlines' contour term; then after the search the winner blended (every joint and the
# heading slerped part of the way towards each of the best other local candidates), its
# arms recombined with those of the best other candidates, and each arm tried with arms
# from all over the dictionary, coarse to fine. On consecutive posture frames (posture on
# every frame) those arm searches run in full once every 0.1 s, and between, each arm
# starts from the last frame's and only its nearest dictionary arms are tried; with
# posture every 2nd or 4th frame they run in full, with the blending, only where the
# search's winner is in doubt (its mean per-camera score below 0.8): a clear winner is
# kept as it is, so a show behind at every 4th frame fits faster there. On consecutive
# posture frames and on the first they always run.
# A posture frame costs several times the paper profile's; the searched start costs one
# slow first posture frame.
#   vfs estimate ... --profile best
# Everything not named here keeps its default (configs/profiles/paper.yaml).
profile:
  version: 4
  description: "fewest failure frames measured: searched start, IoU and contour term, blending, arms from the candidates and the dictionary, carried on consecutive frames, searched in full where in doubt"
initial_posture: search
search:
  similarity: iou
  contour_weight: 0.5
  contour_px: 8
beyond:
  blend_candidates: 5
  blend_fractions: [0.25, 0.5, 0.75]
  arm_donors: 30
  arm_spread: 24
  arm_near: 12
  full_every_s: 0.1
  clear_score: 0.8
