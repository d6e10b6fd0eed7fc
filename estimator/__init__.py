"""Vision library of the virtual fashion show: pure computation, no web, no global state.

A frame set goes in at `pipeline.Pipeline.update(FrameSet) -> Estimate` (frames.py holds
both). Where each step of the paper lives:

  2     body and rig: body.py, skeleton.py; recordings: bvh.py, retarget.py;
        the posture dictionary (greedy clustering by d1, eq. 1): dictionary.py
  3     foreground silhouette and shadows (Fig. 3a): silhouette.py, morphology.py;
        KLT tracking with affine RANSAC: tracking.py; both per camera: observer.py;
        the body centre on the plane H (eq. 2) and the camera areas: position.py, areas.py
  4     the posture fit: posture/ (its __init__ lists the parts): candidates by d1 and d2
        and the two-level search (4.2, eq. 3): posture/search.py; candidate silhouettes:
        posture/render/; similarity with shifts (4.1, eqs. 4-5): posture/similarity.py;
        initialisation (4.3): posture/fit.py (`initial_fit`) and observer.py (tracking starts)
  5     failure counting (Table 1): evaluation.py
  6.1   smooth motion, the recording re-timed to the estimates: smoothing.py
  beyond the paper: free heading (heading.py), the whole-dictionary pass (posture/fit.py),
        the contour term (posture/contour.py), blending and recombination (posture/beyond.py),
        camera bumps (bump.py), calibration (calibration/), synthetic stages (synth/)
  cameras and stage geometry: camera.py; algorithm parameters: config.py
"""
