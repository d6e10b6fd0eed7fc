"""Binary opening and closing with OpenCV's elliptic kernels, on bit-packed rows.

The foreground's opening (radius 2) and closing (radius 5) of the changed window were
four OpenCV passes over a byte per pixel with a non-separable kernel. An elliptic kernel
is a stack of centred horizontal runs, so a dilation is, per output row, the OR over the
kernel's rows of the source row dilated horizontally by that row's half-width, and the
horizontal dilations are word-wide shifts of 64 pixels at a time (erosion likewise with
AND). The result equals `cv2.morphologyEx` with the kernel of
`cv2.getStructuringElement(cv2.MORPH_ELLIPSE, ...)` and OpenCV's default border (outside
the image counts as set for erosion, unset for dilation), tests/test_morphology.py.
Written by hand: OpenCV has no bit-packed morphology.
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit


def ellipse_half_widths(radius_px: int) -> np.ndarray:
    """(2 r + 1,) int64: per row of OpenCV's elliptic kernel of radius r, the half-width
    of its centred run of ones (a row of the kernel covers x - w .. x + w)."""
    if radius_px < 0:
        raise ValueError(f"kernel radius must be >= 0 px, got {radius_px}")
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    out = np.empty(k.shape[0], np.int64)
    for i, row in enumerate(k):
        ones = np.flatnonzero(row)
        w = radius_px - int(ones[0]) if ones.size else -1
        if w < 0 or ones.size != 2 * w + 1 or ones[-1] != radius_px + w:
            raise ValueError(f"elliptic kernel of radius {radius_px}: row {i} is not a centred run of ones")
        out[i] = w
    return out


def open_close(mask: np.ndarray, open_widths: np.ndarray | None, close_widths: np.ndarray | None) -> np.ndarray:
    """(H, W) bool: `mask` (H, W) uint8 or bool (non-zero = set) opened with the kernel of
    `open_widths`, then closed with that of `close_widths` (`ellipse_half_widths`; None
    skips the step), as OpenCV's MORPH_OPEN then MORPH_CLOSE on the same image."""
    if mask.ndim != 2 or mask.dtype not in (np.uint8, np.bool_):
        raise ValueError(f"mask must be (H, W) uint8 or bool, got shape {mask.shape} {mask.dtype}")
    H, W = mask.shape
    bits = _pack(np.ascontiguousarray(mask).view(np.uint8))
    for widths, ops in ((open_widths, (True, False)), (close_widths, (False, True))):
        if widths is None:
            continue
        for erode in ops:
            bits = _morph(bits, W, np.ascontiguousarray(widths, dtype=np.int64), erode)
    out = np.empty((H, W), np.bool_)
    _unpack(bits, out)
    return out


@njit(cache=True, nogil=True)
def _pack(mask: np.ndarray) -> np.ndarray:
    """(H, ceil(W / 64)) uint64, bit x & 63 of word x >> 6 set where mask[y, x] != 0."""
    H, W = mask.shape
    nw = (W + 63) >> 6
    bits = np.zeros((H, nw), np.uint64)
    for y in range(H):
        row = mask[y]
        for w in range(nw):
            word = np.uint64(0)
            for b in range(min(64, W - 64 * w)):
                word |= np.uint64(row[64 * w + b] != 0) << np.uint64(b)
            bits[y, w] = word
    return bits


@njit(cache=True, nogil=True)
def _unpack(bits: np.ndarray, out: np.ndarray) -> None:
    H, W = out.shape
    for y in range(H):
        row = out[y]
        for x in range(W):
            row[x] = (bits[y, x >> 6] >> np.uint64(x & 63)) & np.uint64(1)


@njit(cache=True, nogil=True)
def _morph(bits: np.ndarray, width: int, half_widths: np.ndarray, erode: bool) -> np.ndarray:
    """One erosion (AND, outside = set) or dilation (OR, outside = unset) of packed rows
    with the kernel whose rows' half-widths are `half_widths` (2 r + 1,)."""
    H, nw = bits.shape
    r = half_widths.size // 2
    wmax = 0
    for w in half_widths:
        wmax = max(wmax, w)
    ones = ~np.uint64(0)
    outside = ones if erode else np.uint64(0)
    pad = np.uint64(0)  # the last word's bits beyond the width
    if width & 63:
        pad = ones << np.uint64(width & 63)
    # horiz[k, y] = row y combined over x - k .. x + k.
    horiz = np.empty((wmax + 1, H, nw), np.uint64)
    for y in range(H):
        for i in range(nw):
            horiz[0, y, i] = bits[y, i]
        if erode:
            horiz[0, y, nw - 1] |= pad
        src = horiz[0, y]
        for k in range(1, wmax + 1):
            s = np.uint64(k)
            t = np.uint64(64 - k)
            for i in range(nw):
                left = src[i - 1] if i > 0 else outside  # pixels x - k come from the word before
                right = src[i + 1] if i + 1 < nw else outside
                up = (src[i] << s) | (left >> t)
                down = (src[i] >> s) | (right << t)
                if erode:
                    horiz[k, y, i] = horiz[k - 1, y, i] & up & down
                else:
                    horiz[k, y, i] = horiz[k - 1, y, i] | up | down
    out = np.empty((H, nw), np.uint64)
    for y in range(H):
        for i in range(nw):
            acc = ones if erode else np.uint64(0)
            for d in range(-r, r + 1):
                yy = y + d
                v = horiz[half_widths[d + r], yy, i] if 0 <= yy < H else outside
                acc = (acc & v) if erode else (acc | v)
            out[y, i] = acc
        out[y, nw - 1] &= ~pad
    return out
