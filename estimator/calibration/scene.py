"""A camera's pose from points the crew measured on the stage: their world positions
(metres) and where they appear in the camera's image (pixels). OpenCV's solvePnPRansac
finds the pose that most points agree on, then the inliers refine it (Levenberg-Marquardt);
a point clicked wrongly is left out and named."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from estimator.calibration.extrinsics import CameraPose
from estimator.calibration.intrinsics import CalibrationError

MIN_SCENE_POINTS = 4
#: A point further than this from where the pose puts it is an outlier (a wrong click).
RANSAC_PX = 4.0


@dataclass(frozen=True)
class ScenePose:
    """pose: the camera's pose (world to camera); outliers: the names of points left out."""

    pose: CameraPose
    outliers: tuple[str, ...]


def pose_from_scene_points(
    K: np.ndarray, dist: np.ndarray, points_world: dict[str, np.ndarray], pixels: dict[str, np.ndarray], camera: str
) -> ScenePose:
    """The pose of one camera (K (3, 3), dist: its lens) from named world points (metres) and
    their pixels in its image; CalibrationError says what is missing or inconsistent."""
    names = [n for n in pixels if n in points_world]
    unknown = sorted(set(pixels) - set(points_world))
    if unknown:
        raise CalibrationError(f"camera {camera}: points {unknown} have pixels but no world position")
    if len(names) < MIN_SCENE_POINTS:
        raise CalibrationError(
            f"camera {camera}: {len(names)} scene points with pixels, at least {MIN_SCENE_POINTS} needed (better 6 or "
            "more, spread over the stage and not all on one line)"
        )
    obj = np.array([points_world[n] for n in names], dtype=np.float64).reshape(-1, 3)
    img = np.array([pixels[n] for n in names], dtype=np.float64).reshape(-1, 2)
    if np.linalg.matrix_rank(obj - obj.mean(axis=0), tol=1e-3) < 2:
        raise CalibrationError(f"camera {camera}: the scene points lie on one line; add points off it")
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        obj, img, K, dist, reprojectionError=RANSAC_PX, iterationsCount=500, flags=cv2.SOLVEPNP_SQPNP
    )
    if not ok or inliers is None or len(inliers) < MIN_SCENE_POINTS:
        raise CalibrationError(
            f"camera {camera}: no pose puts {MIN_SCENE_POINTS} of the {len(names)} points within {RANSAC_PX:g} px of "
            "their pixels: check the lens (intrinsics), the units (metres) and which pixel belongs to which point"
        )
    keep = inliers.ravel().astype(np.intp)
    rvec, tvec = cv2.solvePnPRefineLM(obj[keep], img[keep], K, dist, rvec, tvec)
    R = cv2.Rodrigues(rvec)[0]
    t = tvec.ravel()
    if np.any((obj[keep] @ R.T + t)[:, 2] <= 0):
        raise CalibrationError(f"camera {camera}: the pose puts scene points behind the camera; check the pixels")
    proj, _ = cv2.projectPoints(obj[keep], rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img[keep]) ** 2, axis=1))))
    outliers = tuple(n for i, n in enumerate(names) if i not in set(keep.tolist()))
    return ScenePose(CameraPose(R, t, rms, len(keep)), outliers)
