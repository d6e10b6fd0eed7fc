"""Candidate selection and the two-level posture search (paper sections 4 and 4.2).

Candidates are the dictionary postures within d1 < 60 degrees of the last estimate, sorted
by the appearance distance d2 (eq. 3: the largest image distance of corresponding joints
under orthographic projection), the first n of them. The search tree is built per frame:
every t-th candidate forms the first level, the rest hang under their nearest first-level
posture (by d2); the k best first-level postures have their subtrees searched.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from estimator.camera import Camera


def orthographic_joints(
    joints_body: np.ndarray, cameras: Sequence[Camera], depth_m: Sequence[float], scale: float
) -> np.ndarray:
    """Joint positions in each image under orthographic projection (for d2).

    Args:
        joints_body: (P, J, 3) float metres, body frame (world axes).
        cameras: C cameras.
        depth_m: C distances from each camera to the body (sets pixels per metre).
        scale: matching resolution / camera resolution.

    Returns:
        (C, P, J, 2) float64 pixels at the matching resolution, relative to the body centre.
    """
    out = []
    for cam, z in zip(cameras, depth_m, strict=True):
        f = 0.5 * (cam.K[0, 0] + cam.K[1, 1]) * scale / max(z, 1e-3)
        out.append(f * joints_body @ cam.R[:2].T)
    return np.stack(out)


@njit(cache=True, nogil=True)
def _d2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    C, A, J = a.shape[0], a.shape[1], a.shape[2]
    B = b.shape[1]
    out = np.zeros((A, B))
    for i in range(A):
        for k in range(B):
            m = 0.0
            for c in range(C):
                for j in range(J):
                    dx = a[c, i, j, 0] - b[c, k, j, 0]
                    dy = a[c, i, j, 1] - b[c, k, j, 1]
                    q = dx * dx + dy * dy
                    if q > m:
                        m = q
            out[i, k] = np.sqrt(m)
    return out


def d2(ortho_a: np.ndarray, ortho_b: np.ndarray) -> np.ndarray:
    """Paper eq. 3 over all cameras: max over cameras and joints of |p_a - p_b| (pixels).
    Compiled, because the tree needs the pairwise matrix of ~90 candidates every frame.

    Args:
        ortho_a: (C, A, J, 2); ortho_b: (C, B, J, 2).

    Returns:
        (A, B) float64 pixels.
    """
    a = np.ascontiguousarray(ortho_a, dtype=np.float64)
    b = np.ascontiguousarray(ortho_b, dtype=np.float64)
    if a.ndim != 4 or b.ndim != 4 or a.shape[0] != b.shape[0] or a.shape[2:] != b.shape[2:]:
        raise ValueError(f"d2 needs (C, A, J, 2) and (C, B, J, 2); got {a.shape} and {b.shape}")
    return _d2(a, b)


@njit(cache=True, nogil=True)
def _within_d1(vectors: np.ndarray, ref: np.ndarray, limit: float) -> np.ndarray:
    """(P,) bool: d1(vectors[p], ref) < limit, each row left at its first angle over."""
    P, D = vectors.shape
    out = np.zeros(P, np.bool_)
    two_pi = 2.0 * np.pi
    for p in range(P):
        inside = True
        for i in range(D):
            if abs((vectors[p, i] - ref[i] + np.pi) % two_pi - np.pi) >= limit:
                inside = False
                break
        out[p] = inside
    return out


def near_postures(vectors: np.ndarray, previous: int, d1_max_rad: float) -> np.ndarray:
    """Indices of the prototypes within d1 < threshold of `previous` (always including it).
    Compiled with an early exit per prototype: over a dictionary of thousands this runs
    every frame, and the whole (P, D) wrapped difference costs much more (`make bench`,
    row g)."""
    v = np.ascontiguousarray(vectors, dtype=np.float64)
    near = np.flatnonzero(_within_d1(v, v[previous].copy(), float(d1_max_rad)))
    return near if previous in near else np.append(near, previous)


def nearest_by_d2(ortho: np.ndarray, reference: int, n: int) -> np.ndarray:
    """Positions (<= n,) of the rows of `ortho` (C, K, J, 2) nearest by d2 to row
    `reference`, nearest first (the reference itself first)."""
    dist = d2(ortho[:, [reference]], ortho)[0]
    return np.argsort(dist, kind="stable")[:n]


def coarse_clusters(features: np.ndarray, k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """k-means of the prototypes' heading-normalised joint positions (OpenCV), for the
    periodic search of the whole dictionary.

    Args:
        features: (P, D) float, e.g. root-relative joints turned to face +Z, flattened.
        k: clusters (at most P).

    Returns:
        representatives (k,) prototype indices (the member nearest each centre) and
        labels (P,) cluster of each prototype.
    """
    import cv2

    P = features.shape[0]
    k = int(min(k, P))
    data = np.ascontiguousarray(features, dtype=np.float32)
    cv2.setRNGSeed(seed)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    _, labels, centres = cv2.kmeans(data, k, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
    labels = labels.ravel().astype(np.int64)
    reps = []
    for c in range(k):
        members = np.flatnonzero(labels == c)
        if members.size:
            reps.append(members[np.argmin(((data[members] - centres[c]) ** 2).sum(axis=1))])
    return np.array(reps, dtype=np.int64), labels


def successor_table(
    labels: np.ndarray, files: np.ndarray, horizon: int, limit: int, num_prototypes: int
) -> list[np.ndarray]:
    """For each prototype, the prototypes that followed it in the recorded sequence within
    `horizon` frames (same recording only), the `limit` most frequent first.

    Args:
        labels: (F,) prototype of each recorded frame; files: (F,) recording of each frame.
    """
    from collections import Counter

    counts: list[Counter[int]] = [Counter() for _ in range(num_prototypes)]
    F = labels.size
    for i in range(F):
        p = int(labels[i])
        j_end = min(F, i + horizon + 1)
        nxt = labels[i + 1 : j_end][files[i + 1 : j_end] == files[i]]
        counts[p].update(int(q) for q in set(nxt.tolist()) if q != p)
    return [np.array([q for q, _ in c.most_common(limit)], dtype=np.int64) for c in counts]


@dataclass(frozen=True)
class SearchResult:
    """Outcome of one search: the winner's position in the candidate list, and every score
    that was computed (candidate position -> score)."""

    best: int
    scores: dict[int, float]


def two_level_search(
    num_candidates: int, pairwise_d2: np.ndarray, score: Callable[[np.ndarray], np.ndarray], t: int, k: int
) -> SearchResult:
    """The paper's coarse-to-fine search over a candidate list sorted by d2.

    Args:
        num_candidates: n.
        pairwise_d2: (n, n) distances for attaching second-level postures.
        score: maps candidate positions (B,) int to similarities (B,) (higher is better).
        t: first level = every t-th candidate.
        k: subtrees searched.

    Returns:
        The best candidate among those scored.
    """
    if num_candidates == 0:
        raise ValueError("no candidates to search")
    first = np.arange(0, num_candidates, t)
    # Set operations as boolean look-ups (numpy's setdiff1d and isin sort).
    is_first = np.zeros(num_candidates, bool)
    is_first[first] = True
    rest = np.flatnonzero(~is_first)
    parent = first[np.argmin(pairwise_d2[rest][:, first], axis=1)] if rest.size else np.zeros(0, int)
    s1 = score(first)
    scores = dict(zip(first.tolist(), s1.tolist(), strict=True))
    top = first[np.argsort(-s1, kind="stable")[:k]]
    in_top = np.zeros(num_candidates, bool)
    in_top[top] = True
    second = rest[in_top[parent]]
    if second.size:
        s2 = score(second)
        scores.update(zip(second.tolist(), s2.tolist(), strict=True))
    best = max(scores, key=scores.__getitem__)
    return SearchResult(best, scores)


def exhaustive_search(num_candidates: int, score: Callable[[np.ndarray], np.ndarray]) -> SearchResult:
    s = score(np.arange(num_candidates))
    return SearchResult(int(np.argmax(s)), dict(enumerate(s.tolist())))
