"""Candidate silhouette renderers behind one interface (paper section 4: translate the body
to G, pose it, project its polygons into each view).

`raster` (numba, the CPU default) and `pyrender` (OSMesa, or EGL on a GPU) draw the same
decimated body and agree to IoU >= 0.98 (tests/test_render.py).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from estimator.camera import Camera


class SilhouetteRenderer(Protocol):
    def render(
        self, vertices_world: np.ndarray, camera: Camera, scale: float, roi: tuple[int, int, int, int]
    ) -> np.ndarray:
        """Masks of posed meshes seen by one camera.

        Args:
            vertices_world: (B, V, 3) float metres, world frame, B posed copies of the mesh.
            camera: the camera.
            scale: matching resolution / camera resolution.
            roi: (x0, y0, width, height) in matching pixels; the masks cover this window.

        Returns:
            (B, height, width) uint8 masks, 1 inside the silhouette.
        """
        ...


def make_renderer(kind: str, faces: np.ndarray) -> SilhouetteRenderer:
    if kind == "raster":
        from estimator.posture.render.raster import RasterRenderer

        return RasterRenderer(faces)
    if kind == "pyrender":
        from estimator.posture.render.gl import PyrenderRenderer

        return PyrenderRenderer(faces)
    raise ValueError(f"unknown silhouette renderer {kind!r}; use 'raster' or 'pyrender'")
