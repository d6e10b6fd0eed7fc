"""Intrinsics of one camera from board views (cv2.calibrateCamera), with every rejected view
and its reason, per-view reprojection errors and a map of the image area the views cover."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from estimator.calibration.board import BoardDetection, BoardSpec

MIN_VIEWS = 4
OUTLIER_FACTOR = 3.0  # a view whose error exceeds this many times the median is rejected ...
OUTLIER_MIN_PX = 1.0  # ... and at least this (sub-pixel differences between good views are noise)
COVERAGE_GRID = (8, 6)


class CalibrationError(ValueError):
    """Calibration cannot proceed; the message says why and what to do."""


@dataclass(frozen=True)
class Intrinsics:
    """One camera's intrinsics.

    Attributes:
        K: (3, 3) float64 pixels. dist: (5,) k1 k2 p1 p2 k3.
        rms_px: RMS reprojection error over the used views.
        view_rms_px: view index -> RMS of that view (used views only).
        rejected: view index -> why the view was not used.
        coverage: (rows, cols) fraction of each image cell that holds detected corners'
            convex hulls of at least one view (0 .. 1), COVERAGE_GRID cells.
    """

    size_wh: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    view_rms_px: dict[int, float]
    rejected: dict[int, str] = field(default_factory=dict)
    coverage: np.ndarray = field(default_factory=lambda: np.zeros((COVERAGE_GRID[1], COVERAGE_GRID[0])))


def coverage_map(detections: dict[int, BoardDetection], size_wh: tuple[int, int]) -> np.ndarray:
    """(rows, cols) float: per grid cell, the fraction covered by the views' corner hulls."""
    W, H = size_wh
    mask = np.zeros((H, W), np.uint8)
    for det in detections.values():
        if det.ok and len(det.corners) >= 3:
            hull = cv2.convexHull(det.corners.astype(np.float32)).astype(np.int32)
            cv2.fillConvexPoly(mask, hull, 1)
    cols, rows = COVERAGE_GRID
    small = cv2.resize(mask.astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA)
    return np.clip(small, 0.0, 1.0)


def _points(board: BoardSpec, det: BoardDetection) -> tuple[np.ndarray, np.ndarray]:
    obj = board.object_points()[det.ids].astype(np.float32)
    return obj, det.corners.astype(np.float32)


def calibrate_intrinsics(
    board: BoardSpec, detections: dict[int, BoardDetection], size_wh: tuple[int, int]
) -> Intrinsics:
    """Calibrate from the usable views; rejects views without a board and outlier views.

    Args:
        detections: view index -> the board found in that view's image.
        size_wh: (width, height) pixels of the camera's images.
    Raises:
        CalibrationError: fewer than MIN_VIEWS usable views (the message lists why each failed).
    """
    rejected = {v: d.reason for v, d in detections.items() if not d.ok and d.reason}
    usable = {v: d for v, d in detections.items() if d.ok}
    while True:
        if len(usable) < MIN_VIEWS:
            reasons = "; ".join(f"view {v}: {r}" for v, r in sorted(rejected.items())[:8])
            raise CalibrationError(
                f"{len(usable)} usable board views, at least {MIN_VIEWS} needed (better 15-30, tilted and covering "
                f"the whole image). {reasons}"
            )
        views = sorted(usable)
        obj, img = zip(*(_points(board, usable[v]) for v in views), strict=True)
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(list(obj), list(img), size_wh, None, None)
        per_view = {}
        for v, o, i, r, t in zip(views, obj, img, rvecs, tvecs, strict=True):
            proj, _ = cv2.projectPoints(o, r, t, K, dist)
            per_view[v] = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - i) ** 2, axis=1))))
        med = float(np.median(list(per_view.values())))
        worst = max(per_view, key=lambda v: per_view[v])
        if per_view[worst] > max(OUTLIER_FACTOR * med, OUTLIER_MIN_PX) and len(usable) > MIN_VIEWS:
            rejected[worst] = (
                f"reprojection error {per_view[worst]:.2f} px is over {OUTLIER_FACTOR:g}x the median {med:.2f} px "
                "(motion blur, a bent board, or corners found on something else)"
            )
            del usable[worst]
            continue
        return Intrinsics(
            size_wh=size_wh,
            K=np.asarray(K, dtype=np.float64),
            dist=np.asarray(dist, dtype=np.float64).ravel()[:5],
            rms_px=float(rms),
            view_rms_px=per_view,
            rejected=rejected,
            coverage=coverage_map(usable, size_wh),
        )


def fixed_intrinsics(
    board: BoardSpec,
    K: np.ndarray,
    dist: np.ndarray,
    detections: dict[int, BoardDetection],
    size_wh: tuple[int, int],
) -> Intrinsics:
    """Intrinsics calibrated before (K (3, 3) and dist pixels, e.g. in the workshop), as they
    fit this session's views: each usable view's reprojection RMS after its board pose
    (solvePnP) and the coverage; the lens itself is kept as given."""
    rejected = {v: d.reason for v, d in detections.items() if not d.ok and d.reason}
    per_view = {}
    for v, det in sorted(detections.items()):
        if not det.ok:
            continue
        obj, img = _points(board, det)
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist)
        if not ok:
            rejected[v] = "no board pose fits these corners with the given intrinsics"
            continue
        proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
        per_view[v] = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    rms = float(np.sqrt(np.mean(np.square(list(per_view.values()))))) if per_view else float("nan")
    usable = {v: d for v, d in detections.items() if v in per_view}
    return Intrinsics(
        size_wh=size_wh,
        K=np.asarray(K, dtype=np.float64),
        dist=np.asarray(dist, dtype=np.float64).ravel(),
        rms_px=rms,
        view_rms_px=per_view,
        rejected=rejected,
        coverage=coverage_map(usable, size_wh),
    )
