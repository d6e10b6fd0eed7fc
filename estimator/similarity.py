"""Silhouette similarity (paper section 4.1, eqs. 4-5).

rho_in  = |S_p and S_o| / |S_p|                     (observed inside the candidate)
rho_out = |not S_p and R and S_o| / |not S_p and R|   (observed outside it, within R)

With S_p inside R both follow from |S_p|, |S_o and R|, |R| and the single overlap count
|S_p and S_o|, which is all that is computed per shift d.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, parallel=True, nogil=True)
def _best_shifts(cands: np.ndarray, obs: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
                rho_in = ov[dy, dx] / area_p
                rho_out = (obs_total - ov[dy, dx]) / (area_r - area_p)
                v = rho_in - rho_out
                if v > best[b]:
                    best[b] = v
                    best_dx[b] = dx - s
                    best_dy[b] = dy - s
    return best, best_dx, best_dy


def best_shift_scores(candidates: np.ndarray, observed: np.ndarray, shift_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Per candidate, max over shifts d in [-s, s]^2 of rho_in - rho_out (eq. 5's inner max).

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
    best, dx, dy = _best_shifts(c, padded, s)
    return best, np.stack([dx, dy], axis=1)


def similarity_reference(candidate: np.ndarray, observed: np.ndarray, shift: tuple[int, int]) -> float:
    """rho_in - rho_out of eq. 4 for the candidate moved by `shift` = (dx, dy), computed
    with numpy set operations over the window R (for tests; the candidate must stay
    inside R after the shift)."""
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
    rho_in = (sp & so).sum() / sp.sum()
    rho_out = (~sp & R & so).sum() / (~sp & R).sum()
    return float(rho_in - rho_out)
