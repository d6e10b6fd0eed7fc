"""Numba triangle rasteriser of candidate silhouettes (the CPU default).

Written by hand because the paper's search needs thousands of silhouettes per second and
OpenGL through OSMesa costs milliseconds each; the compiled outline fill of the matching
body (`estimator/posture/render/fill.py`) inside a small window costs far less
(docs/performance.md).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from estimator.camera import Camera
from estimator.posture.render.fill import MeshEdges, fill_bits
from estimator.posture.render.fused import pack_camera, project_batch, supports
from estimator.posture.render.projection import project_scaled


@njit(cache=True, parallel=True, nogil=True)
def rasterize_batch(
    px: np.ndarray,
    faces: np.ndarray,
    edge_ends: np.ndarray,
    edge_faces: np.ndarray,
    edge_signs: np.ndarray,
    height: int,
    width: int,
) -> np.ndarray:
    """Fill the silhouettes of B meshes (their front-facing triangles).

    Args:
        px: (B, 2, V) float32 vertex pixel coordinates in the window, x row and y row
            (pixel centres at integers).
        faces: (F, 3) int32; edge_*: their `MeshEdges`.

    Returns:
        (B, height, width) uint8 masks.
    """
    B = px.shape[0]
    out = np.zeros((B, height, width), np.uint8)
    for b in prange(B):
        # The fused scorer's fill (one rule for both), unpacked to bytes.
        bits = np.zeros((height, (width + 63) // 64), np.uint64)
        fill_bits(px[b], faces, edge_ends, edge_faces, edge_signs, bits, width)
        for y in range(height):
            for x in range(width):
                out[b, y, x] = (bits[y, x >> 6] >> np.uint64(x & 63)) & np.uint64(1)
    return out


class RasterRenderer:
    """Silhouettes by projecting vertices and filling triangles on the CPU."""

    def __init__(self, faces: np.ndarray) -> None:
        self.faces = np.ascontiguousarray(faces, dtype=np.int32)
        self.edges = MeshEdges.of(self.faces)

    def render(
        self, vertices_world: np.ndarray, camera: Camera, scale: float, roi: tuple[int, int, int, int]
    ) -> np.ndarray:
        x0, y0, w, h = roi
        if supports(camera):
            # The fused scorer's projection, so that both see the very same pixels.
            xyz = np.ascontiguousarray(np.asarray(vertices_world, dtype=np.float32).transpose(0, 2, 1))
            px = project_batch(xyz, pack_camera(camera, scale), np.array([x0, y0], np.int64))
        else:
            px = (project_scaled(vertices_world, camera, scale) - np.array([x0, y0])).transpose(0, 2, 1)
        e = self.edges
        px = np.ascontiguousarray(px, dtype=np.float32)
        return rasterize_batch(px, self.faces, e.ends, e.faces, e.signs, int(h), int(w))
