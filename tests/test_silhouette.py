from __future__ import annotations

import cv2
import numpy as np

from estimator.config import SilhouetteConfig
from estimator.silhouette import BackgroundModel


def test_shadow_suppressed_dark_object_kept_and_gain_divided_out() -> None:
    rng = np.random.default_rng(0)
    floor = cv2.GaussianBlur(rng.normal(160, 12, (200, 300)).astype(np.float32), (0, 0), 1.0)
    model = BackgroundModel(np.clip(floor, 0, 255).astype(np.uint8), SilhouetteConfig(adapt_rate=0.0))
    frame = floor.copy() * 1.03  # global gain flicker
    frame[50:110, 40:100] *= 0.6  # a cast shadow: darker, texture kept
    frame[60:150, 180:220] = 70 + rng.normal(0, 2, (90, 40))  # a dark object with its own texture
    mask = model.update(np.clip(frame, 0, 255).astype(np.uint8))
    assert mask[60:150, 180:220].mean() > 0.95
    assert mask[55:105, 45:95].mean() < 0.05
    outside = np.ones_like(mask)
    outside[40:160, 30:230] = False
    assert mask[outside].mean() < 0.001
