"""Foreground silhouettes by background subtraction (paper Fig. 3a), with shadow suppression.

A static background model (absdiff + threshold + morphology: a small fraction of what
OpenCV's MOG2 costs a frame; docs/performance.md). Per frame: a global gain (sensor
flicker) is divided out, pixels that differ from the background are foreground unless
they look like a cast shadow -- the floor seen darker by a roughly constant ratio with its
texture intact -- and the background adapts slowly where nobody stands.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from estimator.config import SilhouetteConfig
from estimator.morphology import ellipse_half_widths, open_close

log = logging.getLogger(__name__)


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def median_image(frames: np.ndarray) -> np.ndarray:
    """(H, W) float32: the per-pixel median of (N, H, W) float32 frames, as `np.median`
    gives it (the mean of the two middle values for even N).

    One partition of a pixel-major copy: `np.median` along the frame axis partitions strided
    columns and, for even N, around two ranks; here the lower middle value is the largest of
    those the partition puts below the upper one. A warm start of a show computes this for
    every camera before its first frame set."""
    if frames.ndim != 3 or frames.shape[0] == 0:
        raise ValueError(f"frames: expected (N, H, W) with N >= 1, got shape {frames.shape}")
    n, h, w = frames.shape
    by_pixel = np.ascontiguousarray(frames.reshape(n, h * w).T)
    k = n // 2
    by_pixel.partition(k, axis=1)
    upper = by_pixel[:, k]
    if n % 2:
        return upper.reshape(h, w).copy()
    lower = by_pixel[:, :k].max(axis=1)
    return ((lower + upper) / np.float32(2)).astype(np.float32).reshape(h, w)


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
        self._initial = median_image(frames)
        self._open = ellipse_half_widths(config.open_px) if config.open_px else None
        self._close = ellipse_half_widths(config.close_px) if config.close_px else None
        self._grow = _disk(6)
        self.reset()

    def reset(self) -> None:
        self.background = self._initial.copy()
        self._grid = gain_grid(self.background)
        self._still = np.ones(self.background.shape, np.uint8)  # where the background adapts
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
        if frame.shape != self.background.shape:
            raise ValueError(f"frame shape {frame.shape} differs from background shape {self.background.shape}")
        roi = self._roi(frame.shape)
        gain = estimate_gain(frame, self.background, grid=self._grid)
        fg = foreground_mask(frame, self.background, self.config, self._open, self._close, roi, gain)
        if roi is not None and (fg.box is None or _reaches_edge(fg.box, roi, frame.shape)):
            roi = None
            fg = foreground_mask(frame, self.background, self.config, self._open, self._close, None, gain)
        self._since_whole = 0 if roi is None else self._since_whole + 1
        self._box = fg.box
        mask, gain, window = fg.mask, fg.gain, fg.window
        self.gain = gain
        self._frames += 1
        n = self.config.adapt_every
        if self.config.adapt_rate > 0 and self._frames % n == 0:
            # Where nobody stands (the mask grown by 6 px), at n times the per-frame rate.
            # The mask is empty outside `window`, so only that part is dilated.
            # `_still` is all ones between calls: only the window is written and put back
            # (a new whole-frame mask and two whole-frame float temporaries every n-th
            # frame were a visible part of a camera's foreground).
            H, W = mask.shape
            still = self._still
            x0 = y0 = x1 = y1 = 0
            if window is not None:
                g = self._grow.shape[0] // 2
                x0, y0, x1, y1 = window
                x0, y0, x1, y1 = max(x0 - g, 0), max(y0 - g, 0), min(x1 + g, W), min(y1 + g, H)
                still[y0:y1, x0:x1] = cv2.dilate(mask[y0:y1, x0:x1].view(np.uint8), self._grow) == 0
            rate = min(1.0, self.config.adapt_rate * n)
            scaled = np.multiply(frame, np.float32(1.0 / gain), dtype=np.float32)
            cv2.accumulateWeighted(scaled, self.background, rate, still)
            still[y0:y1, x0:x1] = 1
            self._grid = gain_grid(self.background)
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


GAIN_STEP_PX = 8


def gain_grid(background: np.ndarray, step: int = GAIN_STEP_PX) -> np.ndarray:
    """The background's samples that `estimate_gain` reads, background[::step, ::step],
    contiguous."""
    return np.ascontiguousarray(background[::step, ::step], dtype=np.float32)


def estimate_gain(
    frame: np.ndarray, background: np.ndarray, step: int = GAIN_STEP_PX, grid: np.ndarray | None = None
) -> float:
    """Global brightness ratio frame/background: the median of frame/background on every
    `step`-th row and column where the background is brighter than 20 (1.0 if none is).

    Args:
        frame: (H, W) uint8 grey.
        background: (H, W) float32 grey.
        grid: `gain_grid(background, step)` kept by the caller, or None to take it here.
            Kept contiguous because strided reads of a whole background that the
            fitting thread has pushed out of the cache were a large part of the gain's
            cost (a cache line per sample).
    """
    if grid is None:
        grid = gain_grid(background, step)
    H, W = frame.shape
    if grid.shape != ((H + step - 1) // step, (W + step - 1) // step):
        raise ValueError(f"gain grid shape {grid.shape} does not match frame shape {frame.shape} at step {step}")
    return float(_gain(frame, grid, step))


@njit(cache=True, nogil=True)
def _gain(frame: np.ndarray, grid: np.ndarray, step: int) -> float:
    """The median of float32 frame/background over the grid, as numpy's median of the
    same float32 samples (compiled with the sampling: numpy's median call cost more than
    the sampling)."""
    out = np.empty(grid.size, np.float32)
    k = 0
    for gy in range(grid.shape[0]):
        for gx in range(grid.shape[1]):
            b = grid[gy, gx]
            if b > 20:
                out[k] = np.float32(frame[gy * step, gx * step]) / b
                k += 1
    if k == 0:
        return 1.0
    return float(np.median(out[:k]))


@njit(cache=True, nogil=True)
def changed_against_background(
    frame: np.ndarray, background: np.ndarray, gain: float, threshold: float, roi: tuple, out: np.ndarray
) -> tuple:
    """out[y - y0, x - x0] = 255 where |frame - gain * background| > threshold * gain, over
    `roi` (x0, y0, x1, y1); returns the set pixels' box (x0, y0, x1, y1) in frame pixels,
    exclusive ends, or x1 = -1 when none is set. One pass instead of five OpenCV calls."""
    rx0, ry0, rx1, ry1 = roi
    g = np.float32(gain)
    t = np.float32(threshold * gain)
    # Without a branch per pixel and over row slices, so that LLVM vectorises it
    # (indexing the 2-D arrays per pixel kept it from doing so): the rows and columns
    # with a set pixel are OR-ed up and their extent found afterwards.
    cols = np.zeros(max(rx1 - rx0, 0), np.uint8)
    by0, by1 = ry1, -1
    for y in range(ry0, ry1):
        fr, br, o = frame[y, rx0:rx1], background[y, rx0:rx1], out[y - ry0]
        any_set = np.uint8(0)
        for i in range(rx1 - rx0):
            v = np.uint8(255) * np.uint8(abs(np.float32(fr[i]) - br[i] * g) > t)
            o[i] = v
            cols[i] |= v
            any_set |= v
        if any_set:
            by0, by1 = min(by0, y), y + 1
    if by1 < 0:
        return rx1, ry1, -1, -1
    bx0 = 0
    while not cols[bx0]:
        bx0 += 1
    bx1 = cols.size
    while not cols[bx1 - 1]:
        bx1 -= 1
    return rx0 + bx0, by0, rx0 + bx1, by1


@njit(cache=True, nogil=True)
def clear_shadows(
    frame: np.ndarray,
    background: np.ndarray,
    changed: np.ndarray,
    inv_gain: float,
    ratio_min: float,
    ratio_max: float,
    texture_min2: float,
    correlation_min: float,
    out: np.ndarray,
) -> None:
    """out = 255 where `changed` (window, uint8) is set and the pixel does not look like a
    cast shadow: over its 7x7 patch, the frame (divided by the gain) is the background
    darkened by a ratio in range, the background has texture (variance above
    `texture_min2`) and the two correlate (zero-mean NCC above `correlation_min`).

    Box sums from summed-area tables of the window, evaluated only where something
    changed (a third of the window); written by hand because the OpenCV version was
    about twenty whole-window passes with temporaries. Patches are clipped at the
    window's edge, which the changed pixels stay 8 px or more away from unless the
    window is cut by the frame's edge or the differenced box's (the latter makes
    `BackgroundModel.update` difference the whole frame again)."""
    H, W = changed.shape
    # The summed-area tables' rows in a ring of 8 (the 7 rows a patch spans and the one
    # above it): the same sums as whole tables, without writing and reading back a
    # table the size of the L2 cache.
    R = 8
    S = np.zeros((R, W + 1, 5))
    row = np.zeros(5)
    r = 3
    done = 0  # table rows 0..done computed (row 0 is zeros)
    for y in range(H):
        ya, yb = max(y - r, 0), min(y + r + 1, H)
        while done < yb:
            cur, prev = S[(done + 1) % R], S[done % R]
            row[:] = 0.0
            for x in range(W):
                gv = np.float64(np.float32(frame[done, x]) * np.float32(inv_gain))
                bv = np.float64(background[done, x])
                row[0] += gv
                row[1] += bv
                row[2] += gv * gv
                row[3] += bv * bv
                row[4] += gv * bv
                for c in range(5):
                    cur[x + 1, c] = prev[x + 1, c] + row[c]
            done += 1
        top, bottom = S[ya % R], S[yb % R]
        for x in range(W):
            if not changed[y, x]:
                out[y, x] = 0
                continue
            xa, xb = max(x - r, 0), min(x + r + 1, W)
            inv_n = 1.0 / ((yb - ya) * (xb - xa))
            a, b, c_, d = bottom[xb], top[xb], bottom[xa], top[xa]
            mg = (a[0] - b[0] - c_[0] + d[0]) * inv_n
            mb = (a[1] - b[1] - c_[1] + d[1]) * inv_n
            var_g = (a[2] - b[2] - c_[2] + d[2]) * inv_n - mg * mg
            var_b = (a[3] - b[3] - c_[3] + d[3]) * inv_n - mb * mb
            cov = (a[4] - b[4] - c_[4] + d[4]) * inv_n - mg * mb
            ratio = mg / (mb + 1e-3)
            ncc = cov / np.sqrt(max(var_g * var_b, 1e-6))
            shadow = ratio_min <= ratio <= ratio_max and var_b > texture_min2 and ncc > correlation_min
            out[y, x] = 0 if shadow else 255


def foreground_mask(
    frame: np.ndarray,
    background: np.ndarray,
    config: SilhouetteConfig,
    open_widths: np.ndarray | None = None,
    close_widths: np.ndarray | None = None,
    roi: tuple[int, int, int, int] | None = None,
    gain: float | None = None,
) -> Foreground:
    """Foreground of one grey frame against a background.

    Args:
        frame: (H, W) uint8 grey.
        background: (H, W) float32 grey.
        open_widths, close_widths: `morphology.ellipse_half_widths` of the opening's and
            the closing's kernels (None: that step is skipped).
        roi: (x0, y0, x1, y1) pixels, exclusive ends: difference only there (the mask is
            empty outside); None: the whole frame.
        gain: the frame/background brightness ratio if the caller has it
            (`estimate_gain`); None: estimated here.
    """
    if frame.shape != background.shape:
        raise ValueError(f"frame shape {frame.shape} differs from background shape {background.shape}")
    H, W = frame.shape
    rx0, ry0, rx1, ry1 = (0, 0, W, H) if roi is None else roi
    if gain is None:
        gain = estimate_gain(frame, background)
    fg8 = np.empty((ry1 - ry0, rx1 - rx0), np.uint8)
    bx0, by0, bx1, by1 = changed_against_background(
        frame, background, gain, config.threshold, (rx0, ry0, rx1, ry1), fg8
    )
    out = np.zeros((H, W), bool)
    if bx1 < 0:
        return Foreground(out, gain, None, None)
    # The shadow test and morphology only where something changed (a few % of the frame).
    m_px = 8 + max(config.open_px, config.close_px)
    y0, y1 = max(by0 - m_px, ry0), min(by1 + m_px, ry1)
    x0, x1 = max(bx0 - m_px, rx0), min(bx1 + m_px, rx1)
    changed = fg8[y0 - ry0 : y1 - ry0, x0 - rx0 : x1 - rx0]
    refined = _refine(frame[y0:y1, x0:x1], background[y0:y1, x0:x1], changed, gain, config, open_widths, close_widths)
    out[y0:y1, x0:x1] = refined
    sx, sy, sw, sh = cv2.boundingRect(refined.view(np.uint8))
    box = None if sw == 0 else (x0 + sx, y0 + sy, x0 + sx + sw, y0 + sy + sh)
    return Foreground(out, gain, (x0, y0, x1, y1), box)


def _refine(
    frame: np.ndarray,
    background: np.ndarray,
    changed: np.ndarray,
    gain: float,
    config: SilhouetteConfig,
    open_widths: np.ndarray | None,
    close_widths: np.ndarray | None,
) -> np.ndarray:
    """Shadow suppression and morphology of a thresholded difference (one window of the
    uint8 frame, the float32 background and the uint8 difference mask)."""
    # Cast shadow: locally the frame is the background darkened by a ratio in range, and
    # it keeps the floor's texture (zero-mean correlation of 7x7 patches); a dark object
    # in front of the floor has its own texture instead. Compiled without the GIL, so the
    # cameras' threads run side by side.
    m: np.ndarray = np.empty(changed.shape, np.uint8)
    clear_shadows(
        frame,
        background,
        changed,
        1.0 / gain,
        config.shadow_ratio_min,
        config.shadow_ratio_max,
        config.shadow_texture_min**2,
        config.shadow_correlation_min,
        m,
    )
    # Opening, then closing, on bit-packed rows (OpenCV's elliptic kernels, the same
    # pixels as its morphologyEx at a fraction of the cost).
    return open_close(m, open_widths, close_widths)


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
