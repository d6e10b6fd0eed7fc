"""Filling a mesh's silhouette into a bit-packed mask from its outline, row by row.

A candidate's silhouette is the union of its triangles wound counter-clockwise on screen
(on the body's surface every line of sight through the silhouette crosses one triangle
wound each way, so the front-facing ones alone give the same union at half the work).
Filling ~1000 triangles of ~3x3 pixels one by one costs per triangle, not per pixel. Here
the fill works from the mesh's *outline* instead: the number of front-facing triangles
covering a pixel centre is the winding number about it of their boundaries, and every edge
shared by two front-facing triangles is crossed once each way, so it cancels. What is left
is the edges between a front-facing triangle and one that is not (a few hundred of the body's
3000), crossed by a few rows each; per row their crossings, sorted, give the spans where
the winding number is positive, and a span is a few word-wide OR-s. The mask is the same
as the per-triangle test's, except where a pixel centre lies exactly on an outline edge
(ties: none in 40 postures of the body at 320x240; on a triangle soup with its vertices
on the pixel grid every other pixel is the same, tests/test_render.py). Written by hand: no
library fills a triangle union into a bit-packed mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class MeshEdges:
    """A triangle mesh's edges with the triangles that use them, for `fill_bits`.

    Each edge appears once with its two ends (E, 2) int32 (vertex indices) and up to two
    (face, sign) uses: `faces` (E, 2) int32 (F, one past the last face, for none) and
    `signs` (E, 2) int32, +1 where the face runs from end 0 to end 1, -1 the other way,
    0 for none. An edge used by more than two faces (the decimated bodies have a few) is
    listed once per two uses, one each way where it can: the fill only sums the uses, so
    any pairing is right, and one that cancels keeps the edge off the outline."""

    ends: np.ndarray
    faces: np.ndarray
    signs: np.ndarray

    @staticmethod
    def of(faces: np.ndarray) -> MeshEdges:
        """The edges of `faces` (F, 3) vertex indices."""
        faces = np.asarray(faces, dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"faces must be (F, 3) vertex indices, got shape {faces.shape}")
        F = faces.shape[0]
        tail, head = faces.ravel(), faces[:, [1, 2, 0]].ravel()  # face f's edges a->b, b->c, c->a
        lo, hi = np.minimum(tail, head), np.maximum(tail, head)
        key = lo * (int(faces.max(initial=0)) + 1) + hi
        sign = np.where(tail == lo, 1, -1)
        # Uses ordered by edge, then alternating in sign where they can, so that a listed
        # pair of a closed surface's edge is one use each way and cancels.
        by_sign = np.lexsort((sign, key))
        same = np.ones(key.size, bool)
        same[1:] = (key[by_sign][1:] != key[by_sign][:-1]) | (sign[by_sign][1:] != sign[by_sign][:-1])
        nth = np.empty(key.size, np.int64)
        nth[by_sign] = np.arange(key.size) - np.flatnonzero(same)[np.cumsum(same) - 1]
        order = np.lexsort((sign, nth, key))
        key = key[order]
        first = np.ones(key.size, bool)
        first[1:] = key[1:] != key[:-1]
        group = np.cumsum(first) - 1
        rank = np.arange(key.size) - np.flatnonzero(first)[group]  # use number within the edge
        edge = np.cumsum(rank % 2 == 0) - 1  # a new listed edge every two uses
        slot = rank % 2
        E = int(edge[-1]) + 1 if key.size else 0
        ends = np.zeros((E, 2), np.int32)
        ends[edge, 0], ends[edge, 1] = lo[order], hi[order]
        used_by = np.full((E, 2), F, np.int32)
        used_by[edge, slot] = np.repeat(np.arange(F), 3)[order]
        signs = np.zeros((E, 2), np.int32)
        signs[edge, slot] = sign[order]
        return MeshEdges(ends, used_by, signs)


@njit(cache=True, nogil=True, error_model="numpy")
def fill_bits(
    px: np.ndarray,
    faces: np.ndarray,
    edge_ends: np.ndarray,
    edge_faces: np.ndarray,
    edge_signs: np.ndarray,
    bits: np.ndarray,
    width: int,
) -> None:
    """OR into `bits` (H, words) uint64 (bit x & 63 of word x >> 6 is pixel x) every pixel
    centre covered by a triangle of `faces` (F, 3) wound counter-clockwise on screen (area
    > 0, so not one with a vertex behind the camera, NaN), edges included; `px` (2, V)
    float32 window pixels, x row and y row (pixel centres at integers), `edge_*` a
    `MeshEdges` of `faces`. (numpy's error model: the one division, by a crossed edge's
    height, is never by zero, and Python's check of it cost a branch.)"""
    H = bits.shape[0]
    F = faces.shape[0]
    front = np.empty(F + 1, np.int32)
    for f in range(F):  # no branch: vectorised
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay = px[0, a], px[1, a]
        front[f] = (px[0, b] - ax) * (px[1, c] - ay) - (px[1, b] - ay) * (px[0, c] - ax) > 0.0
    front[F] = 0
    # The outline: edges whose front-facing uses do not cancel (no branch: a fifth of the
    # edges, in no order the CPU could predict).
    E = edge_ends.shape[0]
    outline = np.empty(E, np.int32)
    turns = np.empty(E, np.int32)
    n = 0
    for e in range(E):
        m = edge_signs[e, 0] * front[edge_faces[e, 0]] + edge_signs[e, 1] * front[edge_faces[e, 1]]
        outline[n] = e
        turns[n] = m
        n += m != 0
    # Crossings of the rows' pixel centres, each row's in its own slots (doubled if a row
    # ever holds more); half-open in y, so a vertex between two edges counts once.
    cap = 32
    while True:
        count = np.zeros(H, np.int32)
        xs = np.empty((H, cap), np.float64)
        ws = np.empty((H, cap), np.int32)
        full = False
        for i in range(n):
            e = outline[i]
            u, v = edge_ends[e, 0], edge_ends[e, 1]
            ux, uy = np.float64(px[0, u]), np.float64(px[1, u])
            vx, vy = np.float64(px[0, v]), np.float64(px[1, v])
            r0 = int(max(np.ceil(min(uy, vy)), 0.0))
            r1 = int(min(np.ceil(max(uy, vy)), np.float64(H)))
            if r0 >= r1:
                continue
            w = turns[i] if vy < uy else -turns[i]
            slope = (vx - ux) / (vy - uy)
            for y in range(r0, r1):
                k = count[y]
                if k == cap:
                    full = True
                    break
                count[y] = k + 1
                xs[y, k] = ux + (y - uy) * slope
                ws[y, k] = w
        if not full:
            break
        cap *= 2
    ones = ~np.uint64(0)
    last = np.float64(width - 1)
    for y in range(H):
        c = count[y]
        xr, wr = xs[y], ws[y]
        for i in range(1, c):  # insertion sort: a row holds a handful
            x, w = xr[i], wr[i]
            j = i - 1
            while j >= 0 and xr[j] > x:
                xr[j + 1] = xr[j]
                wr[j + 1] = wr[j]
                j -= 1
            xr[j + 1] = x
            wr[j + 1] = w
        wind = 0
        start = 0.0
        for i in range(c):
            before = wind
            wind += wr[i]
            if before <= 0 < wind:
                start = xr[i]
            elif wind <= 0 < before:
                xa, xb = max(np.ceil(start), 0.0), min(np.floor(xr[i]), last)
                if xa > xb:
                    continue
                ia, ib = int(xa), int(xb)
                wa, wb = ia >> 6, ib >> 6
                if wa == wb:
                    bits[y, wa] |= (ones >> np.uint64(63 - (ib - ia))) << np.uint64(ia & 63)
                    continue
                bits[y, wa] |= ones << np.uint64(ia & 63)
                for word in range(wa + 1, wb):
                    bits[y, word] = ones
                bits[y, wb] |= ones >> np.uint64(63 - (ib & 63))
