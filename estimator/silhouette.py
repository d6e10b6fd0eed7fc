"""Foreground silhouettes by background subtraction (paper Fig. 3a), with shadow suppression.

A static background model (absdiff + threshold + morphology costs ~0.1 ms; MOG2 6-11 ms, see
DESIGN.md). Per frame: a global gain (sensor flicker) is divided out, pixels that differ
from the background are foreground unless they look like a cast shadow -- the floor seen
darker by a roughly constant ratio with its texture intact -- and the background adapts
slowly where nobody stands.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import cv2
import numpy as np

from estimator.config import SilhouetteConfig

log = logging.getLogger(__name__)


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


class BackgroundModel:
    """Background of one camera; `update(frame) -> mask`.

    Args:
        background: (H, W) uint8 or float grey image(s) of the empty stage; a sequence of
            frames is averaged.
        config: thresholds and rates.
    """

    def __init__(self, background: np.ndarray | Sequence[np.ndarray], config: SilhouetteConfig) -> None:
        frames = np.asarray(background, dtype=np.float32)
        if frames.ndim == 2:
            frames = frames[None]
        if frames.ndim != 3:
            raise ValueError(f"background: expected (H, W) or (N, H, W) grey images, got shape {frames.shape}")
        self.config = config
        self._initial = np.median(frames, axis=0).astype(np.float32)
        self._open = _disk(config.open_px) if config.open_px else None
        self._close = _disk(config.close_px) if config.close_px else None
        self._grow = _disk(6)
        self.reset()

    def reset(self) -> None:
        self.background = self._initial.copy()
        self.gain = 1.0
        self._frames = 0

    @property
    def size_wh(self) -> tuple[int, int]:
        return self.background.shape[1], self.background.shape[0]

    def foreground(self, frame: np.ndarray) -> np.ndarray:
        """(H, W) bool foreground of a grey frame, without adapting the model."""
        return foreground_mask(frame, self.background, self.config, self._open, self._close)[0]

    def update(self, frame: np.ndarray) -> np.ndarray:
        """Foreground mask (H, W) bool of `frame`, then adapt the background."""
        mask, gain, window = foreground_mask(frame, self.background, self.config, self._open, self._close)
        self.gain = gain
        self._frames += 1
        n = self.config.adapt_every
        if self.config.adapt_rate > 0 and self._frames % n == 0:
            # Where nobody stands (the mask grown by 6 px), at n times the per-frame rate.
            # The mask is empty outside `window`, so only that part is dilated.
            H, W = mask.shape
            still = np.ones((H, W), np.uint8)
            if window is not None:
                g = self._grow.shape[0] // 2
                x0, y0, x1, y1 = window
                x0, y0, x1, y1 = max(x0 - g, 0), max(y0 - g, 0), min(x1 + g, W), min(y1 + g, H)
                still[y0:y1, x0:x1] = cv2.dilate(mask[y0:y1, x0:x1].view(np.uint8), self._grow) == 0
            rate = min(1.0, self.config.adapt_rate * n)
            cv2.accumulateWeighted(frame.astype(np.float32) * (1.0 / gain), self.background, rate, still)
        return mask


def _compare(a: np.ndarray, value: float, op: int) -> np.ndarray:
    """uint8 255 where `a op value` (OpenCV; the stubs lack the scalar form)."""
    out: np.ndarray = cv2.compare(a, float(value), op)  # type: ignore[call-overload]
    return out


def estimate_gain(frame: np.ndarray, background: np.ndarray, step: int = 8) -> float:
    """Global brightness ratio frame/background (median over a sparse grid)."""
    f = frame[::step, ::step].astype(np.float32)
    b = background[::step, ::step]
    ok = b > 20
    if not ok.any():
        return 1.0
    return float(np.median(f[ok] / b[ok]))


def foreground_mask(
    frame: np.ndarray,
    background: np.ndarray,
    config: SilhouetteConfig,
    open_kernel: np.ndarray | None = None,
    close_kernel: np.ndarray | None = None,
) -> tuple[np.ndarray, float, tuple[int, int, int, int] | None]:
    """Foreground of one grey frame against a background.

    Args:
        frame: (H, W) uint8 grey.
        background: (H, W) float32 grey.

    Returns:
        mask (H, W) bool, the gain divided out, and the window (x0, y0, x1, y1) pixels,
        exclusive ends, outside which the mask is empty (None: empty everywhere).
    """
    if frame.shape != background.shape:
        raise ValueError(f"frame shape {frame.shape} differs from background shape {background.shape}")
    gain = estimate_gain(frame, background)
    # |f / gain - b| > threshold, in OpenCV calls (whole-frame numpy temporaries cost ms).
    diff = cv2.absdiff(frame.astype(np.float32), background * gain)
    fg8 = _compare(diff, config.threshold * gain, cv2.CMP_GT)
    box = cv2.boundingRect(fg8)
    H, W = fg8.shape
    out = np.zeros((H, W), bool)
    if box[2] == 0:
        return out, gain, None
    # The shadow test and morphology only where something changed (a few % of the frame).
    m_px = 8 + max(config.open_px, config.close_px)
    y0, y1 = max(box[1] - m_px, 0), min(box[1] + box[3] + m_px, H)
    x0, x1 = max(box[0] - m_px, 0), min(box[0] + box[2] + m_px, W)
    g = frame[y0:y1, x0:x1].astype(np.float32) * (1.0 / gain)
    out[y0:y1, x0:x1] = _refine(g, background[y0:y1, x0:x1], fg8[y0:y1, x0:x1] > 0, config, open_kernel, close_kernel)
    return out, gain, (x0, y0, x1, y1)


def _refine(
    g: np.ndarray,
    background: np.ndarray,
    fg: np.ndarray,
    config: SilhouetteConfig,
    open_kernel: np.ndarray | None,
    close_kernel: np.ndarray | None,
) -> np.ndarray:
    """Shadow suppression and morphology of a thresholded difference (one window)."""
    # Cast shadow: locally the frame is the background darkened by a ratio in range, and
    # it keeps the floor's texture (zero-mean correlation of 7x7 patches); a dark object
    # in front of the floor has its own texture instead.
    # All in OpenCV calls: they release the GIL, so the cameras' threads run side by side
    # (numpy's element-wise operations hold it). Same float32 operations as written in
    # numpy, same results.
    k = (7, 7)
    b = background
    mg, mb = cv2.blur(g, k), cv2.blur(b, k)
    var_g = cv2.subtract(cv2.blur(cv2.multiply(g, g), k), cv2.multiply(mg, mg))
    var_b = cv2.subtract(cv2.blur(cv2.multiply(b, b), k), cv2.multiply(mb, mb))
    cov = cv2.subtract(cv2.blur(cv2.multiply(g, b), k), cv2.multiply(mg, mb))
    ratio = cv2.divide(mg, mb + np.float32(1e-3))
    ncc = cv2.divide(cov, cv2.sqrt(cv2.max(cv2.multiply(var_g, var_b), 1e-6)))
    shadow = cv2.bitwise_and(
        cv2.bitwise_and(
            _compare(ratio, config.shadow_ratio_min, cv2.CMP_GE),
            _compare(ratio, config.shadow_ratio_max, cv2.CMP_LE),
        ),
        cv2.bitwise_and(
            _compare(var_b, config.shadow_texture_min**2, cv2.CMP_GT),
            _compare(ncc, config.shadow_correlation_min, cv2.CMP_GT),
        ),
    )
    m: np.ndarray = cv2.bitwise_and(fg.view(np.uint8), cv2.bitwise_not(shadow))
    if open_kernel is not None:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, open_kernel)
    if close_kernel is not None:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, close_kernel)
    return m.astype(bool)
