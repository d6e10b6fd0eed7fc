"""Calibration boards: their geometry (board frame, metres), their printable pattern, and
their detection in an image.

Board frame (OpenCV's ChArUco convention): origin at the outer corner of the squares next to
the first inner corner, x along the rows of squares, y along the columns, z into the board
(away from a viewer looking at its printed face). Inner corner (i, j) lies at
((i + 1) * square_m, (j + 1) * square_m, 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

MIN_CHARUCO_CORNERS = 6  # fewer corners than this fit a pose (and distortion) poorly

#: Chessboard detectors in the order tried, each on a copy whose long side is at most the
#: given pixels (the corners then refined on the full image). The order and sizes were
#: measured on real hand-held photos (docs/calibration.md): OpenCV's classic detector with
#: adaptive threshold and normalisation finds the board in most of them and is the fastest,
#: and finds no more at full size than on a copy of 1280 px; the sector-based detector (SB)
#: in its exhaustive mode finds some of the others, on a copy of 960 px as well as larger.
CHESSBOARD_DETECTORS: tuple[tuple[str, int], ...] = (("classic", 1280), ("sb", 960))


class BoardSpec(BaseModel):
    """A printed board. squares_x, squares_y: squares along x and y (inner corners are one
    fewer each); square_m: side of a square; marker_m: ArUco marker side (ChArUco only)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["chessboard", "charuco"] = "charuco"
    squares_x: int = Field(8, ge=3, le=40)
    squares_y: int = Field(6, ge=3, le=40)
    square_m: float = Field(0.08, gt=0.001, le=1.0)
    marker_m: float | None = Field(0.06, gt=0.0005, le=1.0)
    dictionary: str = Field("DICT_5X5_100", description="OpenCV ArUco dictionary (ChArUco only)")
    refine_markers: bool = Field(
        False,
        description="ChArUco: also look for the markers missed at first where the board says they are (OpenCV's "
        "refineDetectedMarkers): more views and more views shared between cameras, at some cost in corner "
        "accuracy (docs/calibration.md)",
    )

    @model_validator(mode="after")
    def _check(self) -> BoardSpec:
        if self.kind == "charuco":
            if self.marker_m is None or self.marker_m >= self.square_m:
                raise ValueError(f"marker_m must be set and smaller than square_m ({self.square_m} m)")
            if not hasattr(cv2.aruco, self.dictionary):
                raise ValueError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_5X5_100)")
        return self

    @property
    def inner_corners(self) -> tuple[int, int]:
        return self.squares_x - 1, self.squares_y - 1

    @property
    def num_corners(self) -> int:
        cx, cy = self.inner_corners
        return cx * cy

    def object_points(self) -> np.ndarray:
        """(N, 3) float64 metres, board frame: inner corners, row by row (x fastest)."""
        cx, cy = self.inner_corners
        xs, ys = np.meshgrid(np.arange(1, cx + 1), np.arange(1, cy + 1))
        return np.stack([xs.ravel(), ys.ravel(), np.zeros(cx * cy)], axis=1) * self.square_m

    def describe(self) -> str:
        cx, cy = self.inner_corners
        extra = (
            f", markers {self.marker_m * 1000:g} mm {self.dictionary}"
            if self.kind == "charuco" and self.marker_m
            else ""
        )
        squares = f"{self.squares_x}x{self.squares_y} squares ({cx}x{cy} inner corners)"
        return f"{self.kind} {squares}, {self.square_m * 1000:g} mm{extra}"


class _Charuco:
    """OpenCV's board and detector, built once per spec."""

    def __init__(self, spec: BoardSpec) -> None:
        assert spec.marker_m is not None
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
        self.board = cv2.aruco.CharucoBoard((spec.squares_x, spec.squares_y), spec.square_m, spec.marker_m, d)
        params = cv2.aruco.CharucoParameters()
        params.tryRefineMarkers = spec.refine_markers
        self.detector = cv2.aruco.CharucoDetector(self.board, params)


@dataclass(frozen=True)
class BoardDetection:
    """The board as found in one image.

    Attributes:
        ids: (N,) int32 indices into `BoardSpec.object_points()` of the corners found.
        corners: (N, 2) float64 pixels, sub-pixel refined.
        reason: why nothing usable was found (None when the detection is usable).
        method: the detector that found it and the image size it ran on ("classic@720x1280").
    """

    ids: np.ndarray
    corners: np.ndarray
    reason: str | None = None
    method: str = ""

    @property
    def ok(self) -> bool:
        return self.reason is None


def refine_corners(image: np.ndarray, corners: np.ndarray, inner: tuple[int, int]) -> np.ndarray:
    """Chessboard corners (N, 2) pixels refined to sub-pixel accuracy on `image`, in a window
    of about a third of the distance between neighbouring corners (so it never reaches the
    next corner), clamped to 2-15 px."""
    grid = corners.reshape(inner[1], inner[0], 2)
    step = min(
        float(np.min(np.linalg.norm(np.diff(grid, axis=1), axis=2))),
        float(np.min(np.linalg.norm(np.diff(grid, axis=0), axis=2))),
    )
    half = int(np.clip(step / 3.0, 2, 15))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 0.01)
    pts = corners.astype(np.float32).reshape(-1, 1, 2).copy()
    cv2.cornerSubPix(image, pts, (half, half), (-1, -1), criteria)
    return pts.reshape(-1, 2).astype(np.float64)


class BoardDetector:
    """Finds a board's inner corners in grey images."""

    def __init__(self, spec: BoardSpec) -> None:
        self.spec = spec

    @cached_property
    def _charuco(self) -> _Charuco:
        return _Charuco(self.spec)

    def pattern(self, px_per_square: int = 100, margin_squares: float = 0.5) -> np.ndarray:
        """(H, W) uint8 printable image: board point (X, Y) metres lies at pixel coordinate
        (m + X / square_m * px_per_square - 0.5, likewise for Y), m the margin in pixels."""
        sx, sy = self.spec.squares_x, self.spec.squares_y
        m = round(margin_squares * px_per_square)
        size = (sx * px_per_square, sy * px_per_square)
        if self.spec.kind == "charuco":
            img = self._charuco.board.generateImage(size, marginSize=0, borderBits=1)
        else:
            ys, xs = np.mgrid[0:sy, 0:sx]
            cells = ((xs + ys) % 2 == 0).astype(np.uint8) * 255
            img = np.kron(255 - cells, np.ones((px_per_square, px_per_square), np.uint8))
        return cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255)

    def detect(self, image: np.ndarray) -> BoardDetection:
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError(f"detect: expected an (H, W) uint8 grey image, got {image.dtype} {image.shape}")
        empty = np.zeros(0, np.int32), np.zeros((0, 2))
        if self.spec.kind == "chessboard":
            return self.detect_chessboard(image)
        ch_corners, ch_ids, marker_corners, _ = self._charuco.detector.detectBoard(image)
        n_markers = 0 if marker_corners is None else len(marker_corners)
        if ch_ids is None or len(ch_ids) < MIN_CHARUCO_CORNERS:
            n = 0 if ch_ids is None else len(ch_ids)
            why = (
                f"no ArUco markers of {self.spec.dictionary} found: wrong dictionary, board out of view or out of focus"
                if n_markers == 0
                else f"only {n} ChArUco corners from {n_markers} markers (need {MIN_CHARUCO_CORNERS}): "
                "check the board size (squares_x, squares_y) and that more of the board is in view"
            )
            return BoardDetection(*empty, why)
        return BoardDetection(
            ch_ids.reshape(-1).astype(np.int32), ch_corners.reshape(-1, 2).astype(float), method="charuco"
        )

    def detect_chessboard(self, image: np.ndarray) -> BoardDetection:
        """CHESSBOARD_DETECTORS in turn, until one finds the board."""
        tried = []
        for method, long_side in CHESSBOARD_DETECTORS:
            scale = min(1.0, long_side / max(image.shape))
            small = image if scale == 1.0 else cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            if method == "classic":
                flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
                found, corners = cv2.findChessboardCorners(small, self.spec.inner_corners, flags=flags)
            else:
                flags = cv2.CALIB_CB_EXHAUSTIVE
                found, corners = cv2.findChessboardCornersSB(small, self.spec.inner_corners, flags=flags)
            size = f"{small.shape[1]}x{small.shape[0]}"
            tried.append(f"{method} at {size}")
            if found:
                full = refine_corners(image, corners.reshape(-1, 2) / scale, self.spec.inner_corners)
                return BoardDetection(np.arange(self.spec.num_corners, dtype=np.int32), full, method=f"{method}@{size}")
        return BoardDetection(
            np.zeros(0, np.int32),
            np.zeros((0, 2)),
            f"no {self.spec.describe()} found (tried {', '.join(tried)}): the whole board must be in view, "
            "sharp and not glared",
        )

    def as_dict(self) -> dict[str, Any]:
        return self.spec.model_dump()
