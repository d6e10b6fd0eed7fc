"""Tracking the performer in one camera (paper section 3, after Okada et al. IROS 2003).

Corner points on the foreground are tracked with pyramidal KLT on every frame; points that
disagree with an affine motion model fitted by RANSAC are dropped; the target position is
the mean of the remaining points and the tracking window their bounding box. When points
are dropped or re-seeded the mean of the set jumps although the target did not move, so
the target position is carried by the inliers' mean motion from frame to frame, starting
at the mean of the first points. Points are
re-seeded from the foreground when too few remain, and the target is lost after a few
frames without points or foreground.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from estimator.config import TrackingConfig

log = logging.getLogger(__name__)

#: Pixels about the seeding region's box where corners are measured: the corner measure's
#: reach (a 3x3 gradient summed over 5x5: 3 px) plus its local-maximum test (1 px), with
#: room to spare. The corners are those of the whole frame (`seed_corners`).
SEED_MARGIN_PX = 8


def seed_corners(
    grey: np.ndarray, region: np.ndarray, existing: np.ndarray | None, config: TrackingConfig
) -> np.ndarray | None:
    """(N, 1, 2) float32 pixels: `existing` points (or None) and new corners of the grey
    frame (H, W) uint8 inside `region` (H, W) bool, at least `min_distance_px` from them
    and from each other, up to `max_corners` in all (OpenCV's `goodFeaturesToTrack`);
    None where there are none.

    Corners are looked for in the region's box grown by SEED_MARGIN_PX only, not in the
    whole frame, whose corner measure was most of a re-seed's cost: the same corners in the
    same order, since a pixel's measure, its local-maximum test and the quality level (from
    the masked maximum) all lie within the margin."""
    want = config.max_corners - (0 if existing is None else len(existing))
    if want <= 0:
        return existing
    H, W = grey.shape
    bx, by, bw, bh = cv2.boundingRect(np.ascontiguousarray(region, dtype=bool).view(np.uint8))
    if bw == 0:
        return existing
    m = SEED_MARGIN_PX
    x0, y0, x1, y1 = max(bx - m, 0), max(by - m, 0), min(bx + bw + m, W), min(by + bh + m, H)
    mask = region[y0:y1, x0:x1].astype(np.uint8) * 255
    if existing is not None:
        for x, y in existing.reshape(-1, 2):
            cv2.circle(mask, (round(float(x)) - x0, round(float(y)) - y0), int(config.min_distance_px), 0, -1)
    new = cv2.goodFeaturesToTrack(
        grey[y0:y1, x0:x1], want, config.quality, config.min_distance_px, mask=mask, blockSize=5
    )
    if new is None:
        return existing
    new = new.astype(np.float32).reshape(-1, 1, 2) + np.array([x0, y0], np.float32)
    return new if existing is None else np.concatenate([existing, new])


@dataclass(frozen=True)
class TrackState:
    """One camera's tracking result for a frame.

    Attributes:
        active: whether the target is being tracked.
        position_px: (2,) float64 pixels, the target position (None if inactive).
        window_px: (x0, y0, x1, y1) bounding box of the points (None if inactive).
        motion_px: (2,) float64 mean displacement of the inliers since the last frame.
        num_points: inlier count.
        points_px: (N, 2) float32 the tracked points (for overlays).
    """

    active: bool
    position_px: np.ndarray | None = None
    window_px: tuple[float, float, float, float] | None = None
    motion_px: np.ndarray | None = None
    num_points: int = 0
    points_px: np.ndarray | None = None


def largest_component(mask: np.ndarray) -> tuple[np.ndarray, int]:
    """The largest 8-connected component of a bool mask and its area in pixels."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros_like(mask, dtype=bool), 0
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == k, int(stats[k, cv2.CC_STAT_AREA])


def near_foreground(foreground: np.ndarray, points_px: np.ndarray, radius: int) -> np.ndarray:
    """(N,) bool: whether a foreground pixel lies within `radius` (a square) of each point's
    pixel (x, y) = (int(u), int(v)); the same as sampling the mask dilated by a
    (2 radius + 1)^2 square, without dilating the whole frame."""
    if len(points_px) == 0:
        return np.zeros(0, bool)
    out: np.ndarray = _near(foreground, np.ascontiguousarray(points_px, dtype=np.float64), int(radius))
    return out


@njit(cache=True, nogil=True)
def _near(foreground: np.ndarray, points_px: np.ndarray, radius: int) -> np.ndarray:
    # Compiled: the numpy form (index grids, masks and gathers for ~120 points) was a
    # visible part of the tracker's time per camera-frame.
    H, W = foreground.shape
    out = np.zeros(points_px.shape[0], np.bool_)
    for i in range(points_px.shape[0]):
        px, py = int(points_px[i, 0]), int(points_px[i, 1])
        for y in range(max(py - radius, 0), min(py + radius, H - 1) + 1):
            for x in range(max(px - radius, 0), min(px + radius, W - 1) + 1):
                if foreground[y, x]:
                    out[i] = True
                    break
            if out[i]:
                break
    return out


class TargetTracker:
    """KLT + affine-RANSAC tracker of one camera: `update(grey, foreground) -> TrackState`."""

    def __init__(self, config: TrackingConfig) -> None:
        self.config = config
        self._lk = {
            "winSize": (config.window_px, config.window_px),
            "maxLevel": config.pyramid_levels,
            "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03),
        }
        self.reset()

    def reset(self) -> None:
        self._prev: np.ndarray | None = None
        self._pts: np.ndarray | None = None  # (N, 1, 2) float32
        self._position = np.zeros(2)
        self._missing = 0

    @property
    def active(self) -> bool:
        return self._pts is not None

    def start(self, grey: np.ndarray, region: np.ndarray) -> bool:
        """Start tracking the target in `region` (H, W) bool; False if it has no corners."""
        self._pts = seed_corners(grey, region, None, self.config)
        self._prev = grey
        self._missing = 0
        if self._pts is None or len(self._pts) < 4:
            self._pts = None
            return False
        self._position = self._pts.reshape(-1, 2).mean(axis=0).astype(np.float64)
        return True

    def update(self, grey: np.ndarray, foreground: np.ndarray) -> TrackState:
        """Track into the next grey frame (H, W) uint8 given its foreground (H, W) bool."""
        cfg = self.config
        if self._pts is None or self._prev is None:
            self._prev = grey
            return TrackState(False)
        prev_pts = self._pts
        H, W = grey.shape
        # Optionally KLT inside the points' box plus a margin that holds the motion the
        # pyramid can follow and its filters' reach: the pyramids of two small crops
        # instead of two whole frames.
        x0, y0, x1, y1 = 0, 0, W, H
        if cfg.crop_margin_px > 0:
            m = cfg.crop_margin_px
            lo = np.floor(prev_pts.reshape(-1, 2).min(axis=0)).astype(int) - m
            hi = np.ceil(prev_pts.reshape(-1, 2).max(axis=0)).astype(int) + m + 1
            # The corner on the coarsest level's grid, so that the crops' pyramids sample
            # the same pixels as the whole frame's.
            step = 1 << cfg.pyramid_levels
            x0, y0 = max(int(lo[0]) // step * step, 0), max(int(lo[1]) // step * step, 0)
            x1, y1 = min(int(hi[0]), W), min(int(hi[1]), H)
        corner = np.array([x0, y0], np.float32)
        nxt, status, _ = cv2.calcOpticalFlowPyrLK(  # type: ignore[call-overload]
            self._prev[y0:y1, x0:x1], grey[y0:y1, x0:x1], prev_pts - corner, None, **self._lk
        )
        self._prev = grey
        ok = status.reshape(-1).astype(bool) if nxt is not None else np.zeros(len(prev_pts), bool)
        p0 = prev_pts[ok].reshape(-1, 2)
        p1 = nxt[ok].reshape(-1, 2) + corner if nxt is not None else np.zeros((0, 2), np.float32)
        if len(p1) >= 3:
            # Only RANSAC's inlier mask is used; OpenCV's refinement afterwards moves the
            # affine model, never the mask, so it is skipped (refineIters=0).
            _, inl = cv2.estimateAffine2D(p0, p1, method=cv2.RANSAC, ransacReprojThreshold=cfg.ransac_px, refineIters=0)
            keep = inl.reshape(-1).astype(bool) if inl is not None else np.ones(len(p1), bool)
            p0, p1 = p0[keep], p1[keep]
        inside = (p1[:, 0] >= 0) & (p1[:, 0] < W) & (p1[:, 1] >= 0) & (p1[:, 1] < H)
        p0, p1 = p0[inside], p1[inside]
        # Points that slid off the performer onto the background are dropped.
        on_fg = near_foreground(foreground, p1, 2)
        p0, p1 = p0[on_fg], p1[on_fg]
        motion = (p1 - p0).mean(axis=0) if len(p1) else np.zeros(2)

        if len(p1) < cfg.min_corners:
            # Re-seed from the foreground around where the target is.
            region = self._region(foreground, p1)
            if region is not None:
                merged = seed_corners(grey, region, p1.reshape(-1, 1, 2) if len(p1) else None, self.config)
                p1 = merged.reshape(-1, 2) if merged is not None else p1
        if len(p1) < 4 or not foreground.any():
            self._missing += 1
            if self._missing >= cfg.lost_after or len(p1) == 0:
                log.debug("target lost")
                self._pts = None
                return TrackState(False)
        else:
            self._missing = 0
        self._pts = p1.reshape(-1, 1, 2).astype(np.float32)
        self._position = self._position + motion
        x0, y0 = p1.min(axis=0)
        x1, y1 = p1.max(axis=0)
        return TrackState(
            True,
            position_px=self._position.copy(),
            window_px=(float(x0), float(y0), float(x1), float(y1)),
            motion_px=motion.astype(np.float64),
            num_points=len(p1),
            points_px=p1.astype(np.float32),
        )

    def _region(self, foreground: np.ndarray, pts: np.ndarray) -> np.ndarray | None:
        """Foreground component under the remaining points (or the largest one)."""
        n, labels = cv2.connectedComponents(foreground.astype(np.uint8), connectivity=8)
        if n <= 1:
            return None
        if len(pts):
            ids = labels[pts[:, 1].astype(int), pts[:, 0].astype(int)]
            ids = ids[ids > 0]
            if len(ids):
                return labels == np.bincount(ids).argmax()
        comp, _ = largest_component(foreground)
        return comp
