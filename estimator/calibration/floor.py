"""The floor set afterwards: a rigid change of world frame that lays a board, seen by one
camera of a calibrated set, face up on the floor (world X = board x, Z = board y, Y = up)
with its origin at a given point. For a rig whose world frame sits on a camera (`vfs
calibrate --world-camera`, or a rig imported from a tool that puts it there): the relative
poses stay exactly as they were, only the frame they are given in moves.

More photos of the board lying elsewhere on the same floor, by any cameras, pin down which
way is up: the up direction is the mean of the boards' normals and the floor's height the
mean of their heights along it; the first board still gives the origin and the X direction,
so its photo matters most (the closest, sharpest view of the board)."""

from __future__ import annotations

import numpy as np

from estimator.calibration.intrinsics import CalibrationError
from estimator.camera import Camera, CameraSet


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) transform from a rotation and a translation (metres)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(t, dtype=np.float64).ravel()
    return T


def floor_frame(
    T_world_boards: list[np.ndarray], origin_world: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """(4, 4) T_new_old for boards lying face up on one floor, given in the old world frame
    (T_old_board each): up the mean of their normals, the floor through the mean of their
    heights; the first board's origin (dropped onto that floor) at `origin_world` and its x
    axis (made level) along the new X."""
    if not T_world_boards:
        raise ValueError("floor_frame: give at least one board pose")
    ups = np.stack([-T[:3, 2] for T in T_world_boards])  # a face-up board's z points into the floor
    up = ups.mean(axis=0)
    up /= np.linalg.norm(up)
    heights = np.array([up @ T[:3, 3] for T in T_world_boards])
    first = T_world_boards[0]
    x = first[:3, 0] - (first[:3, 0] @ up) * up
    x /= np.linalg.norm(x)
    axes = np.column_stack([x, up, np.cross(x, up)])  # new X, Y (up), Z in the old frame
    origin_old = first[:3, 3] + (heights.mean() - heights[0]) * up
    T_old_new = rigid(axes, origin_old - axes @ np.asarray(origin_world, dtype=np.float64))
    return np.linalg.inv(T_old_new)


def reframe(cams: CameraSet, T_new_old: np.ndarray) -> CameraSet:
    """The cameras with their poses in the new world frame. Camera areas lie on the old
    floor, so they are dropped: set them again in the new one."""
    T_old_new = np.linalg.inv(T_new_old)
    moved = []
    for c in cams.cameras:
        T = rigid(c.R, c.t) @ T_old_new
        moved.append(Camera(c.name, c.size_wh, c.fps, c.K, c.dist, T[:3, :3], T[:3, 3], c.node))
    return CameraSet(tuple(moved), ())


def set_floor(
    cams: CameraSet,
    boards: list[tuple[str, np.ndarray]],
    origin_world: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> CameraSet:
    """`cams` in the frame of the floor on which the boards lie face up, each (camera,
    T_cam_board) as that camera sees it; the first gives the origin and X. CalibrationError
    when a camera would end up below the floor (a board face down, or seen from below)."""
    unknown = sorted({c for c, _ in boards} - set(cams.names))
    if unknown:
        raise CalibrationError(f"cameras {unknown} are none of the set's cameras {list(cams.names)}")
    if not boards:
        raise CalibrationError("give at least one photo of the board lying on the floor")
    T_world_boards = [np.linalg.inv(cams.camera(c).T_cam_world) @ T for c, T in boards]
    new = reframe(cams, floor_frame(T_world_boards, origin_world))
    below = [c.name for c in new.cameras if c.center_world[1] <= 0.0]
    if below:
        raise CalibrationError(
            f"cameras {below} would be below the floor: lay the board flat and face up, seen from above"
        )
    return new
