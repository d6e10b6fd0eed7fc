"""Candidate silhouettes with pyrender (OSMesa by default; EGL where PYOPENGL_PLATFORM=egl).

Renders depth only, one posed mesh at a time, with the camera's intrinsics scaled to the
matching resolution; the silhouette is where depth > 0. Lens distortion is not modelled
by OpenGL: the window is rendered undistorted (use `raster` for distorted cameras).
"""

from __future__ import annotations

import os

import numpy as np

from estimator.camera import Camera


class PyrenderRenderer:
    def __init__(self, faces: np.ndarray) -> None:
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
        import pyrender

        self._pr = pyrender
        self.faces = np.asarray(faces, dtype=np.int32)
        self._renderer: pyrender.OffscreenRenderer | None = None
        self._size = (0, 0)

    def _get_renderer(self, w: int, h: int):
        if self._renderer is None or self._size != (w, h):
            if self._renderer is not None:
                self._renderer.delete()
            self._renderer = self._pr.OffscreenRenderer(w, h)
            self._size = (w, h)
        return self._renderer

    def render(
        self, vertices_world: np.ndarray, camera: Camera, scale: float, roi: tuple[int, int, int, int]
    ) -> np.ndarray:
        pr = self._pr
        x0, y0, w, h = roi
        K = camera.K
        # Pixel-centre convention u' = (u + 0.5) s - 0.5, then shift into the window; OpenGL
        # samples pixel centres at +0.5, hence cx' + 0.5 below.
        fx, fy = K[0, 0] * scale, K[1, 1] * scale
        cx = (K[0, 2] + 0.5) * scale - 0.5 - x0
        cy = (K[1, 2] + 0.5) * scale - 0.5 - y0
        cam = pr.IntrinsicsCamera(fx, fy, cx + 0.5, cy + 0.5, znear=0.05, zfar=100.0)
        pose = np.eye(4)
        pose[:3, :3] = camera.R.T @ np.diag([1.0, -1.0, -1.0])
        pose[:3, 3] = camera.center_world
        renderer = self._get_renderer(int(w), int(h))
        out = np.zeros((len(vertices_world), int(h), int(w)), np.uint8)
        for i, verts in enumerate(vertices_world):
            scene = pr.Scene(bg_color=[0, 0, 0, 0])
            prim = pr.Primitive(
                positions=np.asarray(verts, np.float32), indices=self.faces, mode=pr.constants.GLTF.TRIANGLES
            )
            scene.add(pr.Mesh([prim]))
            scene.add(cam, pose=pose)
            depth = renderer.render(scene, flags=pr.RenderFlags.DEPTH_ONLY)
            out[i] = depth > 0
        return out
