"""Bump detection on a textured synthetic background turned by a known small rotation."""

from __future__ import annotations

import cv2
import numpy as np

from estimator.bump import BumpDetector


def _scene(rng: np.random.Generator) -> np.ndarray:
    img = cv2.GaussianBlur(rng.uniform(0, 255, (480, 640)).astype(np.float32), (0, 0), 3)
    for _ in range(60):  # boxes with corners
        x, y = rng.integers(0, 600), rng.integers(0, 440)
        cv2.rectangle(img, (int(x), int(y)), (int(x) + 30, int(y) + 25), float(rng.uniform(0, 255)), -1)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_a_turned_camera_is_found_and_its_turn_recovered() -> None:
    rng = np.random.default_rng(0)
    ref = _scene(rng)
    K = np.array([[520.0, 0, 320], [0, 520.0, 240], [0, 0, 1]])
    det = BumpDetector(ref, K)
    same = det.update(np.clip(ref + rng.normal(0, 2, ref.shape), 0, 255).astype(np.uint8))
    assert not same.bumped and same.displacement_px < 0.3 and same.tracked > 50

    R_true = cv2.Rodrigues(np.radians([0.4, -0.7, 0.3]))[0]
    H = K @ R_true @ np.linalg.inv(K)
    bumped = det.update(cv2.warpPerspective(ref, H, (640, 480)))
    assert bumped.bumped and bumped.displacement_px > 3
    err = np.degrees(np.linalg.norm(cv2.Rodrigues(bumped.R_delta @ R_true.T)[0]))
    assert err < 0.05, err
