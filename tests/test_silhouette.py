from __future__ import annotations

import cv2
import numpy as np
import pytest

from estimator.config import SilhouetteConfig
from estimator.silhouette import (
    BackgroundModel,
    changed_against_background,
    clear_shadows,
    downscale_mask,
    estimate_gain,
    gain_grid,
    median_image,
)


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


def _walker_frames(n: int, rng: np.random.Generator) -> tuple[np.ndarray, list[np.ndarray]]:
    """A textured floor and frames of a dark textured block walking across it (4 px a
    frame), with sensor noise."""
    floor = cv2.GaussianBlur(rng.normal(150, 14, (240, 320)).astype(np.float32), (0, 0), 1.0)
    frames = []
    for i in range(n):
        f = floor + rng.normal(0, 2.0, floor.shape)
        x = 20 + 4 * i
        f[60:200, x : x + 40] = 60 + rng.normal(0, 6, (140, 40))
        frames.append(np.clip(f, 0, 255).astype(np.uint8))
    return np.clip(floor, 0, 255).astype(np.uint8), frames


def test_box_about_the_last_silhouette_gives_the_whole_frame_masks() -> None:
    """Differencing only about the last silhouette (the default) gives the masks of
    differencing the whole frame, as the silhouette moves and through the whole-frame
    passes."""
    rng = np.random.default_rng(1)
    floor, frames = _walker_frames(40, rng)
    whole = BackgroundModel(floor, SilhouetteConfig(roi_margin_px=0))
    boxed = BackgroundModel(floor, SilhouetteConfig(roi_margin_px=24, full_frame_every=10))
    for f in frames:
        a, b = whole.update(f), boxed.update(f)
        assert a[60:200].any()
        assert np.array_equal(a, b)
        assert boxed.box is not None and whole.box == boxed.box
    assert np.array_equal(whole.background, boxed.background)


def test_someone_entering_outside_the_box_is_found_by_the_next_whole_frame_pass() -> None:
    rng = np.random.default_rng(2)
    floor, frames = _walker_frames(30, rng)
    model = BackgroundModel(floor, SilhouetteConfig(roi_margin_px=16, full_frame_every=5, adapt_rate=0.0))
    found = None
    for i, f in enumerate(frames):
        g = f.copy()
        if i >= 12:
            g[150:230, 270:300] = 40  # a second person, far from the first
        if model.update(g)[150:230, 270:300].mean() > 0.9:
            found = i
            break
    assert found is not None and 12 <= found <= 12 + 5


def test_a_silhouette_reaching_the_box_edge_is_differenced_whole() -> None:
    """A jump larger than the margin: the mask is the whole-frame one on that frame."""
    rng = np.random.default_rng(3)
    floor, frames = _walker_frames(3, rng)
    model = BackgroundModel(floor, SilhouetteConfig(roi_margin_px=8, full_frame_every=100, adapt_rate=0.0))
    ref = BackgroundModel(floor, SilhouetteConfig(roi_margin_px=0, adapt_rate=0.0))
    model.update(frames[0])
    ref.update(frames[0])
    jumped = frames[0].copy()
    jumped[60:200, 20:60] = floor[60:200, 20:60]
    jumped[60:200, 150:190] = np.clip(60 + rng.normal(0, 6, (140, 40)), 0, 255)  # 130 px to the right at once
    assert np.array_equal(model.update(jumped), ref.update(jumped))
    assert model.update(jumped)[60:200, 150:190].mean() > 0.95


def test_downscale_mask_equals_resizing_the_whole_frame() -> None:
    rng = np.random.default_rng(4)
    for size in ((160, 120), (80, 60), (213, 160)):  # 2x, 4x and a fraction (whole-frame path)
        mask = np.zeros((240, 320), bool)
        mask[37:181, 101:143] = rng.random((144, 42)) > 0.3
        box = (101, 37, 143, 181)
        want = cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.5
        assert np.array_equal(downscale_mask(mask, size, box), want), size
    assert not downscale_mask(np.zeros((240, 320), bool), (160, 120), None).any()


def _not_shadow_reference(
    frame: np.ndarray, background: np.ndarray, changed: np.ndarray, gain: float, cfg: SilhouetteConfig
) -> np.ndarray:
    """The shadow test written with OpenCV's 7x7 box filter over the window (float64)."""
    g = frame.astype(np.float64) / gain
    b = background.astype(np.float64)

    def mean(a: np.ndarray) -> np.ndarray:
        out: np.ndarray = cv2.blur(a, (7, 7))
        return out

    mg, mb = mean(g), mean(b)
    var_g, var_b = mean(g * g) - mg * mg, mean(b * b) - mb * mb
    cov = mean(g * b) - mg * mb
    ratio = mg / (mb + 1e-3)
    ncc = cov / np.sqrt(np.maximum(var_g * var_b, 1e-6))
    shadow = (ratio >= cfg.shadow_ratio_min) & (ratio <= cfg.shadow_ratio_max)
    shadow &= (var_b > cfg.shadow_texture_min**2) & (ncc > cfg.shadow_correlation_min)
    return (changed > 0) & ~shadow


def test_compiled_shadow_test_equals_a_box_filter_reference() -> None:
    """Away from the window's edge (where the compiled test clips its patches and the box
    filter reflects), every changed pixel is classified as the box-filter formulation
    does, over a shadow, a dark textured object and plain floor."""
    rng = np.random.default_rng(5)
    cfg = SilhouetteConfig()
    floor = cv2.GaussianBlur(rng.normal(150, 14, (120, 160)).astype(np.float32), (0, 0), 1.0)
    frame = floor * 1.02 + rng.normal(0, 2.0, floor.shape)
    frame[20:70, 20:80] *= 0.6  # shadow
    frame[40:110, 90:130] = 60 + rng.normal(0, 6, (70, 40))  # object
    frame8 = np.clip(frame, 0, 255).astype(np.uint8)
    gain = 1.02
    changed = (np.abs(frame8 / gain - floor) > cfg.threshold).astype(np.uint8) * 255
    got = np.empty(changed.shape, np.uint8)
    clear_shadows(
        frame8,
        floor,
        changed,
        1.0 / gain,
        cfg.shadow_ratio_min,
        cfg.shadow_ratio_max,
        cfg.shadow_texture_min**2,
        cfg.shadow_correlation_min,
        got,
    )
    want = _not_shadow_reference(frame8, floor, changed, gain, cfg)
    inner = (slice(3, -3), slice(3, -3))
    assert changed[inner].mean() > 0.2
    assert np.array_equal(got[inner] > 0, want[inner])
    assert (got[40:110, 90:130] > 0).mean() > 0.95 and (got[25:65, 25:75] > 0).mean() < 0.05


def test_gain_is_numpys_median_of_the_sampled_ratios() -> None:
    """The compiled gain is numpy's median of frame/background (float32) on the sparse
    grid where the background is brighter than 20, for odd and even sample counts, with
    the grid taken here or kept by the caller; 1.0 where no background pixel is bright."""
    rng = np.random.default_rng(7)
    for H, W, step in [(480, 640, 8), (121, 163, 8), (60, 90, 5)]:
        for _trial in range(6):
            background = rng.uniform(0, 255, (H, W)).astype(np.float32)
            background[: H // 3] = rng.uniform(0, 20, (H // 3, W))  # dark part: not sampled
            frame = np.clip(background * rng.uniform(0.9, 1.1) + rng.normal(0, 3, (H, W)), 0, 255).astype(np.uint8)
            b, f = background[::step, ::step], frame[::step, ::step]
            want = float(np.median(f[b > 20].astype(np.float32) / b[b > 20]))
            assert estimate_gain(frame, background, step) == want
            assert estimate_gain(frame, background, step, grid=gain_grid(background, step)) == want
    dark = np.full((40, 40), 10.0, np.float32)
    assert estimate_gain(np.zeros((40, 40), np.uint8), dark) == 1.0
    with pytest.raises(ValueError, match="gain grid shape"):
        estimate_gain(np.zeros((40, 40), np.uint8), dark, grid=gain_grid(dark[:20]))


def test_difference_mask_and_box_equal_numpy() -> None:
    """The compiled difference over a region of interest sets the pixels numpy's
    comparison sets and returns their bounding box (x1 = -1 when none is set)."""
    rng = np.random.default_rng(8)
    background = rng.uniform(30, 220, (120, 160)).astype(np.float32)
    frame = np.clip(background * 1.02 + rng.normal(0, 2, background.shape), 0, 255).astype(np.uint8)
    frame[40:70, 55:90] = 10
    frame[95, 130] = 250
    gain, threshold = 1.02, 18.0
    for roi in [(0, 0, 160, 120), (50, 30, 140, 110), (60, 45, 70, 50), (0, 0, 20, 20)]:
        x0, y0, x1, y1 = roi
        out = np.empty((y1 - y0, x1 - x0), np.uint8)
        box = changed_against_background(frame, background, gain, threshold, roi, out)
        win = np.abs(frame[y0:y1, x0:x1].astype(np.float32) - background[y0:y1, x0:x1] * np.float32(gain))
        want = win > np.float32(threshold * gain)
        assert np.array_equal(out > 0, want) and set(np.unique(out)) <= {0, 255}
        if want.any():
            ys, xs = np.nonzero(want)
            assert box == (x0 + xs.min(), y0 + ys.min(), x0 + xs.max() + 1, y0 + ys.max() + 1)
        else:
            assert box[2] == -1


def test_background_adapts_where_nobody_stands_as_accumulate_weighted_over_the_frame() -> None:
    """Every n-th frame the background moves towards frame / gain at n times the rate,
    except within 6 px of the mask: the same numbers as OpenCV's accumulateWeighted over
    the whole frame with a fresh mask (the model reuses one and writes only its window)."""
    rng = np.random.default_rng(9)
    floor, frames = _walker_frames(24, rng)
    # then she is gone: the whole frame adapts again, where she stood too
    frames += [np.clip(floor + rng.normal(0, 2.0, floor.shape), 0, 255).astype(np.uint8) for _ in range(6)]
    cfg = SilhouetteConfig(adapt_rate=0.01, adapt_every=2)
    model = BackgroundModel(floor, cfg)
    want = floor.astype(np.float32)
    grow = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (13, 13))
    for i, f in enumerate(frames):
        mask = model.update(f)
        if (i + 1) % cfg.adapt_every == 0:
            still = (cv2.dilate(mask.astype(np.uint8), grow) == 0).astype(np.uint8)
            cv2.accumulateWeighted(f.astype(np.float32) * (1.0 / model.gain), want, cfg.adapt_rate * 2, still)
        assert np.array_equal(model.background, want), i
    assert not np.array_equal(want, floor.astype(np.float32))


@pytest.mark.parametrize("n", [1, 2, 3, 30, 31])
def test_the_median_image_is_numpys_median(n: int) -> None:
    """The background's per-pixel median equals `np.median` bit for bit, for odd and even
    counts, on camera-like (integer) and on arbitrary float frames."""
    rng = np.random.default_rng(n)
    grey = rng.integers(0, 256, (n, 24, 32)).astype(np.float32)
    noisy = rng.normal(100.0, 30.0, (n, 24, 32)).astype(np.float32)
    for frames in (grey, noisy):
        got = median_image(frames)
        assert got.dtype == np.float32 and got.shape == (24, 32)
        assert np.array_equal(got, np.median(frames, axis=0).astype(np.float32))
    with pytest.raises(ValueError, match=r"expected \(N, H, W\) with N >= 1, got shape \(0, 24, 32\)"):
        median_image(np.zeros((0, 24, 32), np.float32))
