"""The posture fit (paper section 4) as public parts, composed by `estimator.pipeline.Pipeline`.

index.py       SearchIndex: what the fit derives once from body and dictionary
scoring.py     FrameScorer: one frame's scorer bound to (G, area, masks); PostureFit
fit.py         PostureFitter: local search, whole-dictionary pass, initial posture, heading
beyond.py      blend, recombine_arms / recombine_bases, refine_turns (beyond the paper)
search.py      candidates by d1 and d2, the two-level tree (4, 4.2, eqs. 1, 3)
similarity.py  rho_in - rho_out with shifts (4.1, eqs. 4-5), and the IoU
contour.py     the outlines' contour term (beyond the paper)
blend.py limbs.py   the rotation arithmetic of beyond.py
render/        candidate silhouettes: the fused raster scorer, raster and pyrender masks
"""

from estimator.posture.fit import PostureFitter
from estimator.posture.index import SearchIndex
from estimator.posture.scoring import FrameScorer, MatchingCameras, PostureFit

__all__ = ["FrameScorer", "MatchingCameras", "PostureFit", "PostureFitter", "SearchIndex"]
