"""Bump detection: has a camera moved since its background was taken?

Static background features (corners of the empty stage) are tracked with KLT from the
reference image into the current one. Their median displacement above `threshold_px` means
the camera was bumped. A bump is nearly always a turn of the camera head about its centre,
for which the image motion is the homography H = K R_delta K^-1; R_delta recovers the new
orientation (R_new = R_delta @ R, the centre unchanged).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from estimator.skeleton import check_shape


@dataclass(frozen=True)
class BumpState:
    """displacement_px: median motion of the static features; tracked: how many were found
    again; bumped: displacement above the threshold; R_delta: (3, 3) the camera's turn."""

    displacement_px: float
    tracked: int
    bumped: bool
    R_delta: np.ndarray


class BumpDetector:
    """`update(image) -> BumpState` against the reference (empty-stage) image."""

    def __init__(self, reference: np.ndarray, K: np.ndarray, threshold_px: float = 1.5, max_features: int = 150):
        check_shape("K", K, (3, 3))
        if reference.ndim != 2 or reference.dtype != np.uint8:
            raise ValueError(f"reference: expected an (H, W) uint8 grey image, got {reference.dtype} {reference.shape}")
        self.reference = reference
        self.K = np.asarray(K, dtype=np.float64)
        self.threshold_px = threshold_px
        pts = cv2.goodFeaturesToTrack(reference, max_features, 0.01, 12, blockSize=7)
        self.points = np.zeros((0, 1, 2), np.float32) if pts is None else pts.astype(np.float32)

    def update(self, image: np.ndarray) -> BumpState:
        if len(self.points) < 8:
            return BumpState(0.0, len(self.points), False, np.eye(3))
        moved, status, err = cv2.calcOpticalFlowPyrLK(
            self.reference, image, self.points, None, winSize=(21, 21), maxLevel=3
        )
        ok = status.ravel() == 1
        # Features the performer covers do not match: a large KLT error drops them.
        ok &= err.ravel() < np.percentile(err.ravel()[ok], 75) * 2 if ok.any() else ok
        a, b = self.points[ok].reshape(-1, 2), moved[ok].reshape(-1, 2)
        if len(a) < 8:
            return BumpState(0.0, len(a), False, np.eye(3))
        disp = float(np.median(np.linalg.norm(b - a, axis=1)))
        R = np.eye(3)
        if disp > self.threshold_px:
            H, _ = cv2.findHomography(a, b, cv2.RANSAC, 1.0)
            if H is not None:
                M = np.linalg.inv(self.K) @ H @ self.K
                u, _, vt = np.linalg.svd(M)  # nearest rotation (H is up to scale)
                R = u @ vt
                if np.linalg.det(R) < 0:
                    R = -R
        return BumpState(disp, len(a), disp > self.threshold_px, R)
