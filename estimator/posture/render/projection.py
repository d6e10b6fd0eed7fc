"""Fast projection of many points into a camera at a matching resolution."""

from __future__ import annotations

import cv2
import numpy as np

from estimator.camera import Camera


def project_scaled(points_world: np.ndarray, camera: Camera, scale: float) -> np.ndarray:
    """Pixel coordinates at `scale` x the camera's resolution (OpenCV model, pixel centres
    at integer coordinates: u' = (u + 0.5) * scale - 0.5).

    Args:
        points_world: (..., 3) float metres, world frame.

    Returns:
        (..., 2) float32 pixels; points behind the camera get NaN.
    """
    P = np.asarray(points_world, dtype=np.float64)
    shape = P.shape[:-1]
    X = P.reshape(-1, 3) @ camera.R.T + camera.t
    z = X[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = X[:, 0] / z, X[:, 1] / z
    dist = camera.dist
    if dist.size <= 5:
        k = np.zeros(5)
        k[: dist.size] = dist
        k1, k2, p1, p2, k3 = k
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        K = camera.K
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        uv = np.stack([u, v], axis=1)
    else:  # rational or thin-prism models: let OpenCV do it
        rvec, _ = cv2.Rodrigues(camera.R)
        uv, _ = cv2.projectPoints(P.reshape(-1, 3), rvec, camera.t, camera.K, dist)
        uv = uv.reshape(-1, 2)
    uv = (uv + 0.5) * scale - 0.5
    uv[z <= 1e-6] = np.nan
    return uv.reshape(*shape, 2).astype(np.float32)
