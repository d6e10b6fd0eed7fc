"""Numba triangle rasteriser of candidate silhouettes (the CPU default).

Written by hand because the paper's search needs thousands of silhouettes per second and
OpenGL through OSMesa costs 3-5 ms each (DESIGN.md); a compiled edge-function fill of the
2000-face body inside a small window costs a fraction of a millisecond.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from estimator.camera import Camera
from estimator.render.fused import pack_camera, project_batch, supports
from estimator.render.projection import project_scaled


@njit(cache=True, nogil=True)
def _fill(px: np.ndarray, faces: np.ndarray, out: np.ndarray) -> None:
    H, W = out.shape
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay = px[a, 0], px[a, 1]
        bx, by = px[b, 0], px[b, 1]
        cx, cy = px[c, 0], px[c, 1]
        if not (np.isfinite(ax) and np.isfinite(bx) and np.isfinite(cx)):
            continue
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if not area > 0.0:
            # Only triangles wound one way on screen: on the body's surface every line of
            # sight through the silhouette crosses one of each, so the union is the same
            # (tests/test_render.py) at half the work.
            continue
        x0 = max(int(np.ceil(min(ax, bx, cx))), 0)
        x1 = min(int(np.floor(max(ax, bx, cx))), W - 1)
        y0 = max(int(np.ceil(min(ay, by, cy))), 0)
        y1 = min(int(np.floor(max(ay, by, cy))), H - 1)
        if x0 > x1 or y0 > y1:
            continue
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                w0 = (bx - ax) * (y - ay) - (by - ay) * (x - ax)
                w1 = (cx - bx) * (y - by) - (cy - by) * (x - bx)
                w2 = (ax - cx) * (y - cy) - (ay - cy) * (x - cx)
                if w0 >= 0 and w1 >= 0 and w2 >= 0:
                    out[y, x] = 1


@njit(cache=True, parallel=True)
def rasterize_batch(px: np.ndarray, faces: np.ndarray, height: int, width: int) -> np.ndarray:
    """Fill triangles of B meshes.

    Args:
        px: (B, V, 2) float32 vertex pixel coordinates in the window (pixel centres at
            integers).
        faces: (F, 3) int32.

    Returns:
        (B, height, width) uint8 masks.
    """
    B = px.shape[0]
    out = np.zeros((B, height, width), np.uint8)
    for b in prange(B):
        _fill(px[b], faces, out[b])
    return out


class RasterRenderer:
    """Silhouettes by projecting vertices and filling triangles on the CPU."""

    def __init__(self, faces: np.ndarray) -> None:
        self.faces = np.ascontiguousarray(faces, dtype=np.int32)

    def render(
        self, vertices_world: np.ndarray, camera: Camera, scale: float, roi: tuple[int, int, int, int]
    ) -> np.ndarray:
        x0, y0, w, h = roi
        if supports(camera):
            # The fused scorer's projection, so that both see the very same pixels.
            verts = np.ascontiguousarray(vertices_world, dtype=np.float32)
            px = project_batch(verts, pack_camera(camera, scale), np.array([x0, y0], np.int64))
        else:
            px = project_scaled(vertices_world, camera, scale)
            px[..., 0] -= x0
            px[..., 1] -= y0
        return rasterize_batch(np.ascontiguousarray(px), self.faces, int(h), int(w))
