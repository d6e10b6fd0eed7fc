"""How well a posture dictionary covers a recording: for every frame, the nearest prototype
by the joints' positions in the body frame, and how far it is.

The body frame: the root (Hips) at the origin and the body's heading turned away (a turn
about the vertical), so that a posture counts the same wherever and whichever way it is
danced. Per frame: `joint_cm`, the mean distance of the joints to those of the nearest
prototype, in centimetres; and `angle_deg`, the smallest over the prototypes of the largest
joint-angle difference (the paper's d1, eq. 1, the measure the dictionary was clustered by,
with the heading turned away as well): below the dictionary's threshold, a prototype lies
within it, as it does for every frame the dictionary was built from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator.skeleton import Skeleton, d1, forward_kinematics, posture_vectors

#: Prototypes compared at once per frame block (bounds the (frames, prototypes, joints) work array).
BLOCK_ELEMENTS = 2_000_000


def heading_free(local_rotations: np.ndarray) -> np.ndarray:
    """(B, J, 3, 3) local rotations with the root's turn about +Y (its heading) removed."""
    R = np.array(local_rotations, dtype=np.float64, copy=True)
    forward = R[:, 0] @ np.array([0.0, 0.0, 1.0])  # the root's +Z in the world
    yaw = np.arctan2(forward[:, 0], forward[:, 2])
    c, s = np.cos(-yaw), np.sin(-yaw)
    turn = np.zeros((len(yaw), 3, 3))
    turn[:, 0, 0], turn[:, 0, 2], turn[:, 1, 1], turn[:, 2, 0], turn[:, 2, 2] = c, s, 1.0, -s, c
    R[:, 0] = turn @ R[:, 0]
    return R


def body_frame_joints(skeleton: Skeleton, local_rotations: np.ndarray) -> np.ndarray:
    """(B, J, 3) metres: the joints of each posture in the body frame (module docstring)."""
    _, joints = forward_kinematics(skeleton, heading_free(local_rotations), np.zeros((len(local_rotations), 3)))
    return joints


@dataclass(frozen=True)
class Coverage:
    """Per frame of the recordings: nearest (F,) prototype index by the joints, joint_cm (F,)
    mean joint distance to it, angle_deg (F,) the smallest d1 to any prototype."""

    nearest: np.ndarray
    joint_cm: np.ndarray
    angle_deg: np.ndarray


def coverage(
    skeleton: Skeleton,
    prototype_rotations: np.ndarray,
    frame_rotations: np.ndarray,
    posture_joint_indices: np.ndarray,
) -> Coverage:
    """The nearest prototype of every frame and how far it is.

    Args:
        skeleton: the rig of both (the dictionary's body).
        prototype_rotations: (P, J, 3, 3) local rotations of the dictionary's prototypes.
        frame_rotations: (F, J, 3, 3) local rotations of the recordings' frames.
        posture_joint_indices: the joints of the posture vectors (the dictionary's).
    """
    proto = body_frame_joints(skeleton, prototype_rotations)
    frames = body_frame_joints(skeleton, frame_rotations)
    P, J = proto.shape[0], proto.shape[1]
    if P == 0:
        raise ValueError("coverage: the dictionary holds no prototypes")
    nearest = np.empty(len(frames), dtype=np.int64)
    best = np.empty(len(frames))
    rows = max(1, BLOCK_ELEMENTS // (P * J))
    for lo in range(0, len(frames), rows):
        block = frames[lo : lo + rows]
        dist = np.linalg.norm(block[:, None] - proto[None], axis=-1).mean(axis=-1)  # (b, P) metres
        nearest[lo : lo + rows] = np.argmin(dist, axis=1)
        best[lo : lo + rows] = dist[np.arange(len(block)), nearest[lo : lo + rows]]
    # The root is one of the paper's posture joints: its heading is turned away here too.
    vec_f = posture_vectors(heading_free(frame_rotations), posture_joint_indices)
    vec_p = posture_vectors(heading_free(prototype_rotations), posture_joint_indices)
    angle = np.empty(len(frames))
    rows = max(1, BLOCK_ELEMENTS // (P * vec_p.shape[1]))
    for lo in range(0, len(frames), rows):
        angle[lo : lo + rows] = d1(vec_f[lo : lo + rows, None], vec_p[None]).min(axis=1)
    return Coverage(nearest, best * 100.0, np.degrees(angle))
