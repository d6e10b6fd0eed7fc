"""Heading (rotation about the vertical) of postures, for heading-free matching.

The paper's dictionary holds postures at the headings she had in the recordings, so a bow
recorded facing the audience cannot be recognised when she bows facing the side. With
`search.heading: free` (our default) a posture is (prototype, yaw offset): each candidate
is turned about the vertical through the root to face where she faced at the last
estimate, successors keep their recorded turn, and the winner's heading is refined. Angles
in radians; +yaw turns +Z towards +X (right-handed, Y up).
"""

from __future__ import annotations

import numpy as np


def root_heading(root_rotations: np.ndarray) -> np.ndarray:
    """(...,) radians: heading of the rig's forward axis (+Z) under (..., 3, 3) root rotations."""
    forward = root_rotations[..., :, 2]
    return np.arctan2(forward[..., 0], forward[..., 2])


def yaw_matrices(yaw: np.ndarray | float) -> np.ndarray:
    """(..., 3, 3) rotations about +Y by `yaw` (...,) radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros((*np.shape(yaw), 3, 3))
    R[..., 0, 0] = c
    R[..., 0, 2] = s
    R[..., 1, 1] = 1.0
    R[..., 2, 0] = -s
    R[..., 2, 2] = c
    return R


def turn_about_vertical(points: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Points (P, N, 3) turned about +Y, row p by `yaw[p]` (P,) radians; (P, N, 3).

    The same numbers as `yaw_matrices(yaw) @ point` for every point (the zero terms add
    nothing), written out because numpy's einsum for it costs far more."""
    yaw = np.asarray(yaw, dtype=np.float64)
    if points.ndim != 3 or points.shape[2] != 3 or yaw.shape != points.shape[:1]:
        raise ValueError(f"turn_about_vertical needs points (P, N, 3) and yaw (P,); got {points.shape}, {yaw.shape}")
    c = np.cos(yaw)[:, None]
    s = np.sin(yaw)[:, None]
    x, z = points[..., 0], points[..., 2]
    out = np.empty(points.shape, dtype=np.result_type(points, c))
    out[..., 0] = c * x + s * z
    out[..., 1] = points[..., 1]
    out[..., 2] = -s * x + c * z
    return out


def yaw_quaternions(yaw: np.ndarray | float) -> np.ndarray:
    """(..., 4) wxyz quaternions of rotations about +Y by `yaw` radians."""
    h = 0.5 * np.asarray(yaw, dtype=np.float64)
    q = np.zeros((*np.shape(h), 4))
    q[..., 0] = np.cos(h)
    q[..., 2] = np.sin(h)
    return q


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions (broadcasting)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def turn_root(rotations_wxyz: np.ndarray, yaw: float) -> np.ndarray:
    """(J, 4) local rotations with the root (joint 0) turned by `yaw` radians about +Y."""
    out = np.array(rotations_wxyz, dtype=np.float64, copy=True)
    out[0] = quat_multiply(yaw_quaternions(float(yaw)), out[0])
    return out
