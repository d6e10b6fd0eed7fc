from __future__ import annotations

import cv2
import numpy as np
import pytest

from estimator.morphology import ellipse_half_widths, open_close


def _opencv(mask: np.ndarray, open_r: int | None, close_r: int | None) -> np.ndarray:
    m = mask.astype(np.uint8) * 255
    for r, op in ((open_r, cv2.MORPH_OPEN), (close_r, cv2.MORPH_CLOSE)):
        if r is not None:
            m = cv2.morphologyEx(m, op, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    return m > 0


@pytest.mark.parametrize("shape", [(1, 1), (3, 70), (40, 64), (57, 129), (120, 200), (9, 300)])
def test_open_close_equals_opencv(shape: tuple[int, int]) -> None:
    """Pixel for pixel OpenCV's MORPH_OPEN then MORPH_CLOSE with its elliptic kernels and
    default border, for every radius up to 6, on speckled blobs touching the edges."""
    rng = np.random.default_rng(shape[0] * 1000 + shape[1])
    H, W = shape
    for trial in range(4):
        blobs = cv2.GaussianBlur(rng.uniform(0, 1, shape).astype(np.float32), (0, 0), 1.0 + trial) > 0.5
        mask = blobs ^ (rng.uniform(0, 1, shape) < 0.05)  # speckle and holes
        if trial == 3:
            mask[:] = True  # all set: erosion must keep the edges (outside counts as set)
        for open_r, close_r in [(2, 5), (0, 0), (1, None), (None, 3), (4, 6), (6, 1), (None, None)]:
            ow = None if open_r is None else ellipse_half_widths(open_r)
            cw = None if close_r is None else ellipse_half_widths(close_r)
            got = open_close(mask.astype(np.uint8) * 255, ow, cw)
            want = _opencv(mask, open_r, close_r)
            assert got.shape == (H, W) and got.dtype == bool
            assert np.array_equal(got, want), (shape, trial, open_r, close_r)


def test_half_widths_of_the_radius_5_ellipse() -> None:
    assert ellipse_half_widths(5).tolist() == [0, 3, 4, 5, 5, 5, 5, 5, 4, 3, 0]
    with pytest.raises(ValueError, match="radius"):
        ellipse_half_widths(-1)
    with pytest.raises(ValueError, match="uint8 or bool"):
        open_close(np.zeros((4, 4), np.int32), None, ellipse_half_widths(1))
