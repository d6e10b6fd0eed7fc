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
from dataclasses import dataclass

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
        self._box: tuple[int, int, int, int] | None = None  # the last mask's set pixels, x0 y0 x1 y1
        self._since_whole = 0

    @property
    def size_wh(self) -> tuple[int, int]:
        return self.background.shape[1], self.background.shape[0]

    @property
    def box(self) -> tuple[int, int, int, int] | None:
        """(x0, y0, x1, y1) pixels, exclusive ends: the last mask's set pixels (None: empty)."""
        return self._box

    def foreground(self, frame: np.ndarray) -> np.ndarray:
        """(H, W) bool foreground of a grey frame, without adapting the model."""
        return foreground_mask(frame, self.background, self.config, self._open, self._close).mask

    def _roi(self, shape: tuple[int, ...]) -> tuple[int, int, int, int] | None:
        """Where to difference this frame: the last silhouette's box grown by the margin,
        or None (the whole frame) when there is none or a whole-frame pass is due."""
        m = self.config.roi_margin_px
        if self._box is None or m == 0 or self._since_whole >= self.config.full_frame_every:
            return None
        H, W = shape
        x0, y0, x1, y1 = self._box
        return max(x0 - m, 0), max(y0 - m, 0), min(x1 + m, W), min(y1 + m, H)

    def update(self, frame: np.ndarray) -> np.ndarray:
        """Foreground mask (H, W) bool of `frame`, then adapt the background.

        While someone is in view, only the box about the last silhouette is differenced
        (the whole-frame difference was a large part of the foreground's cost); every
        `full_frame_every` frames, and whenever the silhouette reaches the box's edge or
        is gone from it, the whole frame is."""
        roi = self._roi(frame.shape)
        fg = foreground_mask(frame, self.background, self.config, self._open, self._close, roi)
        if roi is not None and (fg.box is None or _reaches_edge(fg.box, roi, frame.shape)):
            roi = None
            fg = foreground_mask(frame, self.background, self.config, self._open, self._close)
        self._since_whole = 0 if roi is None else self._since_whole + 1
        self._box = fg.box
        mask, gain, window = fg.mask, fg.gain, fg.window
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


@dataclass(frozen=True)
class Foreground:
    """One frame's foreground (`foreground_mask`).

    Attributes:
        mask: (H, W) bool.
        gain: the frame/background brightness ratio divided out.
        window: (x0, y0, x1, y1) pixels, exclusive ends, outside which the mask is empty
            (None: empty everywhere).
        box: (x0, y0, x1, y1) pixels, exclusive ends, the bounding box of the mask's set
            pixels (None: empty).
    """

    mask: np.ndarray
    gain: float
    window: tuple[int, int, int, int] | None
    box: tuple[int, int, int, int] | None


def _reaches_edge(box: tuple[int, int, int, int], roi: tuple[int, int, int, int], shape: tuple[int, ...]) -> bool:
    """Whether the silhouette's box comes within 2 px of an edge of `roi` that is not the
    frame's edge (the silhouette may go on outside it)."""
    H, W = shape
    e = 2
    return (
        (roi[0] > 0 and box[0] < roi[0] + e)
        or (roi[1] > 0 and box[1] < roi[1] + e)
        or (roi[2] < W and box[2] > roi[2] - e)
        or (roi[3] < H and box[3] > roi[3] - e)
    )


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
    roi: tuple[int, int, int, int] | None = None,
) -> Foreground:
    """Foreground of one grey frame against a background.

    Args:
        frame: (H, W) uint8 grey.
        background: (H, W) float32 grey.
        roi: (x0, y0, x1, y1) pixels, exclusive ends: difference only there (the mask is
            empty outside); None: the whole frame.
    """
    if frame.shape != background.shape:
        raise ValueError(f"frame shape {frame.shape} differs from background shape {background.shape}")
    H, W = frame.shape
    rx0, ry0, rx1, ry1 = (0, 0, W, H) if roi is None else roi
    gain = estimate_gain(frame, background)
    # |f / gain - b| > threshold, in OpenCV calls (whole-frame numpy temporaries cost ms).
    diff = cv2.absdiff(frame[ry0:ry1, rx0:rx1].astype(np.float32), background[ry0:ry1, rx0:rx1] * gain)
    fg8 = _compare(diff, config.threshold * gain, cv2.CMP_GT)
    bx, by, bw, bh = cv2.boundingRect(fg8)
    out = np.zeros((H, W), bool)
    if bw == 0:
        return Foreground(out, gain, None, None)
    # The shadow test and morphology only where something changed (a few % of the frame).
    m_px = 8 + max(config.open_px, config.close_px)
    y0, y1 = max(ry0 + by - m_px, ry0), min(ry0 + by + bh + m_px, ry1)
    x0, x1 = max(rx0 + bx - m_px, rx0), min(rx0 + bx + bw + m_px, rx1)
    g = frame[y0:y1, x0:x1].astype(np.float32) * (1.0 / gain)
    changed = fg8[y0 - ry0 : y1 - ry0, x0 - rx0 : x1 - rx0] > 0
    refined = _refine(g, background[y0:y1, x0:x1], changed, config, open_kernel, close_kernel)
    out[y0:y1, x0:x1] = refined
    sx, sy, sw, sh = cv2.boundingRect(refined.view(np.uint8))
    box = None if sw == 0 else (x0 + sx, y0 + sy, x0 + sx + sw, y0 + sy + sh)
    return Foreground(out, gain, (x0, y0, x1, y1), box)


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


def downscale_mask(mask: np.ndarray, size_wh: tuple[int, int], box: tuple[int, int, int, int] | None) -> np.ndarray:
    """(h, w) bool: `mask` (H, W) bool averaged over each output pixel's area (INTER_AREA),
    set where more than half of it is set. `box` (x0, y0, x1, y1), exclusive ends, holds
    every set pixel (None: none); with a whole number of input pixels per output pixel
    only the blocks about it are averaged (the same numbers as the whole frame's)."""
    H, W = mask.shape
    w, h = size_wh
    out = np.zeros((h, w), bool)
    if box is None:
        return out
    if W % w or H % h:
        out[:] = cv2.resize(mask.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) > 0.5
        return out
    kx, ky = W // w, H // h
    x0, y0 = box[0] // kx, box[1] // ky
    x1, y1 = -(-box[2] // kx), -(-box[3] // ky)
    block = mask[y0 * ky : y1 * ky, x0 * kx : x1 * kx].astype(np.float32)
    out[y0:y1, x0:x1] = cv2.resize(block, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA) > 0.5
    return out
