"""Silhouette similarity (paper section 4.1, eqs. 4-5).

rho_in  = |S_p and S_o| / |S_p|                     (observed inside the candidate)
rho_out = |not S_p and R and S_o| / |not S_p and R|   (observed outside it, within R)

With S_p inside R both follow from |S_p|, |S_o and R|, |R| and the single overlap count
|S_p and S_o|, which is all that is computed per shift d.

Beyond the paper (`search.similarity: iou`, not the default): the intersection over
union |S_p and S_o| / (|S_p| + |S_o and R| - |S_p and S_o|), from the same counts. Eq. 5
divides the observed pixels outside the candidate by all of R outside it, so an arm she
holds out that the candidate lacks costs a few times less than the same arm drawn where
she has none; the union weighs the two alike (docs/estimation.md has the suite's figures).
Either can have the outlines' contour term mixed in (`search.contour_weight`,
`estimator/posture/contour.py`).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from estimator.posture.contour import contour_similarity_reference, mixed_score

#: `search.similarity` values, in the order of the codes the compiled kernels take.
MEASURES = ("paper", "iou")


def measure_code(name: str) -> int:
    if name not in MEASURES:
        raise ValueError(f"similarity must be one of {MEASURES}, got {name!r}")
    return MEASURES.index(name)


@njit(cache=True, inline="always")
def score_from_counts(overlap: float, area_p: float, obs_total: float, area_r: float, measure: int) -> float:
    """The similarity of a candidate of `area_p` pixels overlapping `overlap` of the
    `obs_total` observed pixels of a window of `area_r` (0 < area_p < area_r): eq. 4's
    rho_in - rho_out (measure 0) or the intersection over union (measure 1)."""
    if measure == 1:
        return overlap / (area_p + obs_total - overlap)
    return overlap / area_p - (obs_total - overlap) / (area_r - area_p)


@njit(cache=True, parallel=True, nogil=True)
def _best_shifts(cands: np.ndarray, obs: np.ndarray, s: int, measure: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    B, H, W = cands.shape
    n_shift = 2 * s + 1
    area_r = float(H * W)
    obs_total = 0.0
    for y in range(H):
        for x in range(W):
            obs_total += obs[y + s, x + s]
    best = np.full(B, -2.0)
    best_dx = np.zeros(B, np.int64)
    best_dy = np.zeros(B, np.int64)
    for b in prange(B):
        ov = np.zeros((n_shift, n_shift))
        area_p = 0.0
        for y in range(H):
            for x in range(W):
                if cands[b, y, x]:
                    area_p += 1.0
                    for dy in range(n_shift):
                        row = y + dy
                        for dx in range(n_shift):
                            ov[dy, dx] += obs[row, x + dx]
        if area_p == 0.0 or area_p >= area_r:
            continue
        for dy in range(n_shift):
            for dx in range(n_shift):
                # Shifting the candidate by d == reading the observation at p + d; the
                # observation is padded by s, so obs[y + s + d] is at index y + dy.
                v = score_from_counts(ov[dy, dx], area_p, obs_total, area_r, measure)
                if v > best[b]:
                    best[b] = v
                    best_dx[b] = dx - s
                    best_dy[b] = dy - s
    return best, best_dx, best_dy


def best_shift_scores(
    candidates: np.ndarray,
    observed: np.ndarray,
    shift_px: int,
    similarity: str = "paper",
    contour: tuple[np.ndarray, int, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per candidate, max over shifts d in [-s, s]^2 of rho_in - rho_out (eq. 5's inner
    max), or of the intersection over union with `similarity="iou"`; with `contour` =
    (R's window of `estimator.posture.contour.observed_contour_distance`, tau, weight w > 0),
    (1 - w) * that + w * the contour term at that shift.

    The window R is the candidates' frame, (H, W); `observed` covers the same window. A
    shifted candidate reads the observation outside the window as empty.

    Args:
        candidates: (B, H, W) uint8/bool candidate silhouettes S_p.
        observed: (H, W) uint8/bool observed foreground S_o within R.
        shift_px: s.

    Returns:
        scores (B,) float64 in [-1, 1] and shifts (B, 2) int (dx, dy) pixels.
    """
    c = np.ascontiguousarray(candidates, dtype=np.uint8)
    o = np.ascontiguousarray(observed, dtype=np.uint8)
    if c.ndim != 3 or o.shape != c.shape[1:]:
        raise ValueError(f"candidates (B, H, W) and observed (H, W) must share H, W; got {c.shape} and {o.shape}")
    s = int(shift_px)
    padded = np.zeros((o.shape[0] + 2 * s, o.shape[1] + 2 * s), np.float64)
    padded[s : s + o.shape[0], s : s + o.shape[1]] = o
    best, dx, dy = _best_shifts(c, padded, s, measure_code(similarity))
    if contour is not None and contour[2] > 0:
        distance, tau, weight = contour
        for b in np.flatnonzero(best > -2.0):
            e = contour_similarity_reference(c[b], distance, (int(dx[b]), int(dy[b])), tau)
            best[b] = mixed_score(best[b], e, weight)
    return best, np.stack([dx, dy], axis=1)


def similarity_reference(
    candidate: np.ndarray, observed: np.ndarray, shift: tuple[int, int], similarity: str = "paper"
) -> float:
    """rho_in - rho_out of eq. 4 (or the intersection over union) for the candidate
    moved by `shift` = (dx, dy), computed with numpy set operations over the window R
    (for tests; the candidate must stay inside R after the shift)."""
    H, W = observed.shape
    dx, dy = shift
    ys, xs = np.nonzero(candidate.astype(bool))
    ys, xs = ys + dy, xs + dx
    if ys.min() < 0 or xs.min() < 0 or ys.max() >= H or xs.max() >= W:
        raise ValueError("the shifted candidate leaves the window R")
    sp = np.zeros((H, W), bool)
    sp[ys, xs] = True
    so = observed.astype(bool)
    R = np.ones((H, W), bool)
    if similarity == "iou":
        return float((sp & so).sum() / (sp | so).sum())
    rho_in = (sp & so).sum() / sp.sum()
    rho_out = (~sp & R & so).sum() / (~sp & R).sum()
    return float(rho_in - rho_out)
