"""Synthetic calibration footage: a board seen by calibrated cameras, rendered exactly.

Every camera pixel's ray (lens distortion included, via cv2.undistortPoints) is intersected
with the board plane and the printed pattern is sampled there, supersampled 3x3 for
antialiasing. No GL: the ground truth (camera intrinsics and poses, board poses) is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from estimator.calibration.board import BoardDetector, BoardSpec
from estimator.calibration.extrinsics import R_WORLD_FLOORBOARD
from estimator.camera import Camera, CameraSet, look_at

SUPERSAMPLE = 3
PX_PER_SQUARE = 120


@dataclass(frozen=True)
class BoardPose:
    """T_world_board: X_world = R @ X_board + t (metres). floor: lying face up on the floor."""

    R: np.ndarray
    t: np.ndarray
    floor: bool = False


class BoardRenderer:
    """Renders one board into grey camera images."""

    def __init__(self, board: BoardSpec, seed: int = 0) -> None:
        self.board = board
        pattern = BoardDetector(board).pattern(PX_PER_SQUARE, margin_squares=0.5)
        # Printed contrast: black ink is not black, paper not white.
        self.texture = (30 + pattern.astype(np.float32) * (200 / 255)).astype(np.float32)
        self.margin_px = 0.5 * PX_PER_SQUARE
        self.rng = np.random.default_rng(seed)
        self._rays: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._walls: dict[str, np.ndarray] = {}

    def _camera_rays(self, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        """x and y, each (H*s, W*s) float64, of the unit-depth rays (z = 1) in the camera
        frame of the supersampled pixels."""
        if cam.name not in self._rays:
            W, H = cam.size_wh
            s = SUPERSAMPLE
            u = (np.arange(W * s) + 0.5) / s - 0.5
            v = (np.arange(H * s) + 0.5) / s - 0.5
            uu, vv = np.meshgrid(u, v)
            pts = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64)[:, None, :]
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
            norm = cv2.undistortPoints(pts, cam.K, cam.dist, None, None, None, crit).reshape(H * s, W * s, 2)
            self._rays[cam.name] = (np.ascontiguousarray(norm[..., 0]), np.ascontiguousarray(norm[..., 1]))
        return self._rays[cam.name]

    def _background(self, cam: Camera) -> np.ndarray:
        """(H*s, W*s) float32: a smooth grey gradient (a wall), different per camera; the
        same for every view, so made once per camera."""
        if cam.name not in self._walls:
            W, H = cam.size_wh
            s = SUPERSAMPLE
            yy, xx = np.mgrid[0 : H * s, 0 : W * s].astype(np.float32)
            self._walls[cam.name] = 95 + 35 * np.sin(xx / (W * s) * 2.1 + len(cam.name)) * np.cos(yy / (H * s) * 1.7)
        return self._walls[cam.name]

    def render(self, cam: Camera, pose: BoardPose, noise_sigma: float = 1.5) -> np.ndarray:
        """(H, W) uint8: the board over a shaded background, with sensor noise."""
        W, H = cam.size_wh
        x, y = self._camera_rays(cam)
        # Ray origin and directions in the board frame; a direction's z is 1 in the camera
        # frame, so each board-frame component is x * R[k, 0] + y * R[k, 1] + R[k, 2]
        # (scalar passes over the pixels: far cheaper than an (N, 3) matrix product).
        R_bc = pose.R.T @ cam.R.T
        o_b = pose.R.T @ (cam.center_world - pose.t)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = -o_b[2] / (x * R_bc[2, 0] + y * R_bc[2, 1] + R_bc[2, 2])
        scale = PX_PER_SQUARE / self.board.square_m
        offset = self.margin_px - 0.5

        def board_px(k: int) -> np.ndarray:
            """The hits' k-th board coordinate in texture pixels, float32."""
            return (offset + scale * (o_b[k] + lam * (x * R_bc[k, 0] + y * R_bc[k, 1] + R_bc[k, 2]))).astype(np.float32)

        map_x, map_y = board_px(0), board_px(1)
        bad = ~np.isfinite(lam) | (lam <= 0)
        map_x[bad] = -1e6
        big = cv2.remap(self.texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=-1)
        big = np.where(big < 0, self._background(cam), big)
        img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)
        img = img + self.rng.normal(0.0, noise_sigma, img.shape)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _facing(center: np.ndarray, toward: np.ndarray, roll_deg: float, tilt: np.ndarray) -> np.ndarray:
    """R_world_board of a board at `center` whose printed face (-z) looks toward `toward`,
    rolled about its normal and tilted by the small rotation vector `tilt` (radians)."""
    R_cam, _ = look_at(toward, center)  # a "camera" at `toward` looking at the board: +z toward the board
    R_wb = R_cam.T  # board axes = that camera's axes: x right, y down, z away from the viewer
    roll = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(roll_deg)]))[0]
    return cv2.Rodrigues(tilt)[0] @ R_wb @ roll


def _floor_spot(cam: Camera, ahead_m: float, aside_m: float) -> np.ndarray:
    """(3,) metres: a point on the floor `ahead_m` in front of the camera (along its optical
    axis projected onto the floor) and `aside_m` to its right."""
    fwd = cam.R[2].copy()
    fwd[1] = 0.0
    fwd /= np.linalg.norm(fwd)
    right = np.array([-fwd[2], 0.0, fwd[0]])
    c = cam.center_world
    return np.array([c[0], 0.0, c[2]]) + ahead_m * fwd + aside_m * right


def board_poses(board: BoardSpec, cameras: CameraSet, n: int, seed: int, floors: int = 1) -> list[BoardPose]:
    """A calibration session of `n` hand-held board poses, then the board laid on the floor.

    Per area, in turn: the board held 1.5-3.2 m in front of one of the area's cameras, somewhere
    in its central field of view, facing it (tilted up to about 25 degrees, rolled up to 30:
    views for intrinsics); or held between the area's cameras facing their midpoint, which
    both see at once (views for extrinsics). Last, the board face up on the floor at the first
    area's centre (the world origin view), then `floors - 1` more floor placements, one per
    area in turn, turned at random (they fix the floor plane)."""
    rng = np.random.default_rng(seed)
    size = np.array([board.squares_x * board.square_m, board.squares_y * board.square_m, 0.0])
    poses = []
    areas = cameras.areas
    for i in range(n):
        area = areas[(i // 3) % len(areas)]
        pair = [cameras.camera(c) for c in area.cameras]
        kind = i % 3
        if kind < 2:
            cam = pair[kind % len(pair)]
            W, H = cam.size_wh
            px = np.array([[rng.uniform(0.2, 0.8) * W, rng.uniform(0.25, 0.75) * H]])
            ray = np.linalg.solve(cam.K, np.array([px[0, 0], px[0, 1], 1.0]))
            centre = cam.center_world + cam.R.T @ (ray / np.linalg.norm(ray)) * rng.uniform(1.5, 3.2)
            toward = cam.center_world
        else:
            eyes = np.array([c.center_world for c in pair])
            mid = eyes.mean(axis=0)
            ahead = np.mean([c.R[2] for c in pair], axis=0)  # where the pair looks
            centre = mid + ahead / np.linalg.norm(ahead) * rng.uniform(3.0, 4.5)
            centre[1] = rng.uniform(1.0, 1.6)
            toward = mid
        R = _facing(centre, toward, rng.uniform(-30, 30), rng.uniform(-0.45, 0.45, 3))
        poses.append(BoardPose(R, centre - R @ (size / 2)))
    a = areas[0]
    # On the floor 2.5 m in front of the first area's first camera, where it sees the board
    # at a usable angle (from a side camera the runway's centre is too oblique).
    spot = _floor_spot(cameras.camera(a.cameras[0]), 2.5, 0.0)
    origin = spot - np.array([size[0] / 2, 0.0, size[1] / 2])
    poses.append(BoardPose(R_WORLD_FLOORBOARD.copy(), origin, floor=True))
    for k in range(1, floors):
        a = areas[k % len(areas)]
        cam = cameras.camera(a.cameras[k // len(areas) % len(a.cameras)])
        spot = _floor_spot(cam, rng.uniform(2.2, 3.0), rng.uniform(-0.6, 0.6))
        turn = rng.uniform(-0.5, 0.5)
        c, s = np.cos(turn), np.sin(turn)
        R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]) @ R_WORLD_FLOORBOARD
        poses.append(BoardPose(R, spot - R @ (size / 2), floor=True))
    return poses
