"""The contour term of the silhouette similarity (beyond the paper: `search.contour_weight`).

Eq. 5 and the intersection over union count pixels, so a hand or a forearm, a few pixels
across at the matching resolution, moves a score by a few hundredths of the silhouette's
area however far off it is. Along the outline the same limb is a larger share (its two
long sides), and how far off it is can be measured: the truncated chamfer distance
between the candidate's outline and the observed one (chamfer matching of outlines is the
usual cure for area measures' blindness to thin parts).

Per camera, at the shift the area measure chose:

    e = 1 - (mean over C_p of min(dist(., C_o), tau) + mean over C_o of min(dist(., C_p), tau)) / (2 tau)

with C_p, C_o the candidate's and the observed outline (pixels of the silhouette with a
4-neighbour outside it), dist the chessboard distance in matching pixels and tau
`search.contour_px`. e is 1 when the outlines coincide and 0 when they are at least tau
apart everywhere; both directions count, so an arm she holds out that the candidate lacks
(observed outline far from the candidate's) costs as much as one the candidate holds out
where she has none. The search's score for a camera becomes (1 - w) * area measure + w * e.

`observed_contour_distance` is computed once per frame and camera on the whole matching
mask; the windows R read it (so the distance counts observed outline outside R too), and
C_o of the second term is its zero set inside R. For the fused scorer the distances are
handed over as bands (distance <= k for k < tau, `estimator.posture.render.fused.pack_bands`),
whose bit-packed AND with the candidate's outline, dilated k times, counts the pixels
within k (`estimator/posture/render/fused.py`).
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit

_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def outline(mask: np.ndarray, border_inside: bool = True) -> np.ndarray:
    """(H, W) bool: the pixels of `mask` with a 4-neighbour outside it. With
    `border_inside`, outside the image counts as inside, so a silhouette the image cuts
    has no outline along the cut (the observed one); else as outside (a candidate in its
    window R, as the fused scorer reads it)."""
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    if border_inside:
        eroded = cv2.erode(m, _CROSS)
    else:
        eroded = cv2.erode(m, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return (m > 0) & (eroded == 0)


def observed_contour_distance(mask: np.ndarray, tau: int) -> np.ndarray:
    """(H, W) uint8: each pixel's chessboard distance to the outline of the observed
    silhouette `mask`, clipped to `tau` (tau everywhere when nothing is observed).

    Computed in the silhouette's bounding box grown by tau + 1 (the rest is tau): no
    outline lies outside the box, and the crop's edges away from the image's border hold
    no silhouette, so the outline is the same as the whole image's."""
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    out = np.full(m.shape, tau, np.uint8)
    x, y, w, h = cv2.boundingRect(m)
    if w == 0:
        return out
    g = tau + 1
    x0, y0 = max(x - g, 0), max(y - g, 0)
    x1, y1 = min(x + w + g, m.shape[1]), min(y + h + g, m.shape[0])
    edge = outline(m[y0:y1, x0:x1])
    if not edge.any():
        return out
    dist = cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_C, 3)
    out[y0:y1, x0:x1] = np.minimum(dist, tau)
    return out


@njit(cache=True, inline="always")
def contour_score_from_hits(near_p: float, outline_p: float, near_o: float, outline_o: float, tau: int) -> float:
    """e from the sums over k < tau of the candidate's outline pixels within k of the
    observed outline (`near_p`, of `outline_p`) and of the observed outline pixels within
    k of the candidate's (`near_o`, of `outline_o`): sum_k [dist > k] = min(dist, tau)."""
    mean_p = (tau * outline_p - near_p) / outline_p if outline_p > 0 else float(tau)
    mean_o = (tau * outline_o - near_o) / outline_o if outline_o > 0 else float(tau)
    return 1.0 - (mean_p + mean_o) / (2.0 * tau)


@njit(cache=True, inline="always")
def mixed_score(area_score: float, e: float, weight: float) -> float:
    """A camera's score with the contour term: (1 - w) * area measure + w * e."""
    return (1.0 - weight) * area_score + weight * e


def contour_similarity_reference(
    candidate: np.ndarray, observed_distance: np.ndarray, shift: tuple[int, int], tau: int
) -> float:
    """e for the candidate moved by `shift` = (dx, dy) against a window of
    `observed_contour_distance` (for tests and the unfused matcher; direct distance
    transforms instead of bands). Window pixels the shift moves outside R count tau."""
    H, W = observed_distance.shape
    dx, dy = shift
    c_p = outline(candidate, border_inside=False)
    ys, xs = np.nonzero(c_p)
    qy, qx = ys + dy, xs + dx
    inside = (qy >= 0) & (qy < H) & (qx >= 0) & (qx < W)
    d_p = np.full(ys.size, float(tau))
    d_p[inside] = np.minimum(observed_distance[qy[inside], qx[inside]], tau)
    oy, ox = np.nonzero(np.asarray(observed_distance) == 0)
    d_o = np.full(oy.size, float(tau))
    if c_p.any():
        to_p = cv2.distanceTransform((~c_p).astype(np.uint8), cv2.DIST_C, 3)
        py, px = oy - dy, ox - dx
        ok = (py >= 0) & (py < H) & (px >= 0) & (px < W)
        d_o[ok] = np.minimum(to_p[py[ok], px[ok]], tau)
    near_p = float(ys.size * tau - d_p.sum())
    near_o = float(oy.size * tau - d_o.sum())
    return contour_score_from_hits(near_p, float(ys.size), near_o, float(oy.size), tau)
