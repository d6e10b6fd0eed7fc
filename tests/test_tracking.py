from __future__ import annotations

import cv2
import numpy as np
import pytest

from estimator.config import TrackingConfig
from estimator.tracking import TargetTracker, near_foreground, seed_corners


def _scene(
    shift: np.ndarray, texture: np.ndarray, bg: np.ndarray, top_left: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Background with the textured patch translated by a sub-pixel shift."""
    M = np.float32([[1, 0, top_left[0] + shift[0]], [0, 1, top_left[1] + shift[1]]])
    H, W = bg.shape
    patch = cv2.warpAffine(texture, M, (W, H), flags=cv2.INTER_CUBIC)
    mask = cv2.warpAffine(np.ones_like(texture), M, (W, H), flags=cv2.INTER_NEAREST) > 0
    img = np.where(mask, patch, bg)
    return np.clip(img, 0, 255).astype(np.uint8), mask


def test_klt_follows_a_translating_texture_within_half_a_pixel() -> None:
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (120, 60)).astype(np.float32), (0, 0), 1.5)
    texture = cv2.normalize(texture, None, 20, 235, cv2.NORM_MINMAX)
    bg = np.full((480, 640), 90.0, np.float32)
    top_left = np.array([200.0, 150.0])
    velocity = np.array([1.37, -0.61])  # px per frame
    tracker = TargetTracker(TrackingConfig())
    img, mask = _scene(np.zeros(2), texture, bg, top_left)
    assert tracker.start(img, mask)
    p0 = tracker.update(img, mask).position_px
    errors = []
    for k in range(1, 41):
        img, mask = _scene(velocity * k, texture, bg, top_left)
        state = tracker.update(img, mask)
        assert state.active
        errors.append(np.linalg.norm((state.position_px - p0) - velocity * k))
    assert max(errors) < 0.5, max(errors)


def test_lost_when_the_target_leaves() -> None:
    rng = np.random.default_rng(1)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (80, 40)).astype(np.float32), (0, 0), 1.5)
    bg = np.full((240, 320), 90.0, np.float32)
    tracker = TargetTracker(TrackingConfig(lost_after=3))
    img, mask = _scene(np.zeros(2), texture, bg, np.array([100.0, 80.0]))
    assert tracker.start(img, mask)
    empty = np.full((240, 320), 90, np.uint8)
    states = [tracker.update(empty, np.zeros((240, 320), bool)) for _ in range(4)]
    assert not states[-1].active and not tracker.active


def test_near_foreground_equals_sampling_the_dilated_mask() -> None:
    rng = np.random.default_rng(3)
    fg = rng.random((60, 80)) > 0.97
    pts = np.concatenate([rng.uniform([-0.5, -0.5], [80.0, 60.0], (400, 2)), [[0, 0], [79.9, 59.9], [0.2, 59.0]]])
    dilated = cv2.dilate(fg.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    inside = (pts[:, 0] >= 0) & (pts[:, 1] >= 0)
    want = dilated[pts[inside, 1].astype(int), pts[inside, 0].astype(int)]
    assert np.array_equal(near_foreground(fg, pts[inside], 2), want)
    assert near_foreground(fg, np.zeros((0, 2)), 2).shape == (0,)


@pytest.mark.parametrize("crop_margin_px", [0, 48])
def test_klt_follows_a_fast_target(crop_margin_px: int) -> None:
    """Whole frame or a crop about the points, a target moving 12 px a frame is kept (the
    paper's walk at 1.2 m/s seen from 4 m at 100 fps moves ~1.5 px; a run close to a
    camera ~10 px)."""
    rng = np.random.default_rng(1)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (120, 60)).astype(np.float32), (0, 0), 1.5)
    texture = cv2.normalize(texture, None, 20, 235, cv2.NORM_MINMAX)
    bg = np.full((480, 640), 90.0, np.float32)
    top_left = np.array([60.0, 150.0])
    velocity = np.array([12.0, 1.5])
    tracker = TargetTracker(TrackingConfig(crop_margin_px=crop_margin_px))
    img, mask = _scene(np.zeros(2), texture, bg, top_left)
    assert tracker.start(img, mask)
    start = tracker.update(img, mask).position_px
    assert start is not None
    for k in range(1, 30):
        img, mask = _scene(velocity * k, texture, bg, top_left)
        state = tracker.update(img, mask)
        assert state.active and state.position_px is not None
        assert np.abs(state.position_px - start - velocity * k).max() < 0.5


def test_affine_refinement_leaves_ransacs_inliers_alone() -> None:
    """The tracker skips OpenCV's refinement of the affine model (refineIters=0) because
    it uses only the inlier mask, which the refinement does not change."""
    rng = np.random.default_rng(5)
    for trial in range(20):
        p0 = rng.uniform(0, 300, (80, 2)).astype(np.float32)
        A = np.array([[1.0 + rng.normal(0, 0.02), rng.normal(0, 0.02)], [rng.normal(0, 0.02), 1.0]])
        p1 = (p0 @ A.T + rng.normal(0, 2.0, 2) + rng.normal(0, 0.4, p0.shape)).astype(np.float32)
        p1[: 10 + trial] += rng.uniform(-30, 30, (10 + trial, 2)).astype(np.float32)  # outliers
        kw = {"method": cv2.RANSAC, "ransacReprojThreshold": 1.5}
        _, refined = cv2.estimateAffine2D(p0, p1, **kw)
        _, plain = cv2.estimateAffine2D(p0, p1, refineIters=0, **kw)
        assert refined is not None and np.array_equal(refined, plain)
        assert 40 < int(plain.sum()) < 80 - 8


@pytest.mark.parametrize("where", ["inside", "at the corner"])
def test_seeded_corners_are_those_of_the_whole_frame(where: str) -> None:
    """Corners measured in the region's box plus a margin are the whole frame's, in the
    same order: a textured region inside the frame and one reaching its corner, with and
    without points already held (kept clear of by min_distance_px)."""
    rng = np.random.default_rng(3)
    grey = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 1.2).astype(np.uint8)
    region = np.zeros(grey.shape, bool)
    if where == "inside":
        region[60:170, 100:190] = True
    else:
        region[:90, 250:] = True
    cfg = TrackingConfig()

    def whole_frame(existing: np.ndarray | None) -> np.ndarray | None:
        mask = region.astype(np.uint8) * 255
        for x, y in [] if existing is None else existing.reshape(-1, 2):
            cv2.circle(mask, (round(float(x)), round(float(y))), int(cfg.min_distance_px), 0, -1)
        want = cfg.max_corners - (0 if existing is None else len(existing))
        new = cv2.goodFeaturesToTrack(grey, want, cfg.quality, cfg.min_distance_px, mask=mask, blockSize=5)
        new = new.astype(np.float32).reshape(-1, 1, 2)
        return new if existing is None else np.concatenate([existing, new])

    first = seed_corners(grey, region, None, cfg)
    assert first is not None and len(first) == cfg.max_corners
    np.testing.assert_array_equal(first, whole_frame(None))
    held = first[::4]
    np.testing.assert_array_equal(seed_corners(grey, region, held, cfg), whole_frame(held))
    assert seed_corners(grey, np.zeros_like(region), held, cfg) is held
