"""Kinematic tree, forward kinematics, posture vectors and the paper's posture distance d1.

Conventions (docs/formats.md): metres and radians; world Y up. A joint's *local rotation* is
relative to its rest orientation, and every rest orientation of the body's rig is the
identity (world-aligned), so the rest posture is "all local rotations = identity". BVH
skeletons use the same recursion with their own rest frames (see `estimator.bvh`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

log = logging.getLogger(__name__)

#: Euler convention of posture vectors: intrinsic Y (heading) then X then Z, the outermost
#: angle being the one a walking body changes most at its root.
EULER_ORDER = "YXZ"

#: The paper's N_b = 21 estimated joints, in the names of the body's cmu_mb rig.
DEFAULT_POSTURE_JOINTS: tuple[str, ...] = (
    "Hips",
    "LowerBack",
    "Spine",
    "Spine1",
    "Neck",
    "Neck1",
    "Head",
    "LeftShoulder",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "RightShoulder",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
)


def check_shape(name: str, array: np.ndarray, shape: Sequence[int | None]) -> None:
    """Raise ValueError unless `array.shape` matches `shape` (None matches any size)."""
    if array.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, array.shape, strict=True)):
        expected = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {expected}, got {tuple(array.shape)}")


@dataclass(frozen=True)
class Skeleton:
    """A kinematic tree.

    Attributes:
        names: joint names, parents before children.
        parents: index of each joint's parent, -1 for the root.
        rest_offsets: (J, 3) float64 metres; offset of each joint from its parent in the
            parent's rest frame; for the root, its rest position in the body frame.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    rest_offsets: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.names)
        if len(self.parents) != n:
            raise ValueError(f"Skeleton: {n} names but {len(self.parents)} parents")
        if len(set(self.names)) != n:
            raise ValueError("Skeleton: joint names are not unique")
        for i, p in enumerate(self.parents):
            if (i == 0) != (p == -1) or p >= i:
                raise ValueError(f"Skeleton: joint {self.names[i]!r} has parent {p}; parents must precede children")
        offsets = np.asarray(self.rest_offsets, dtype=np.float64)
        check_shape("Skeleton.rest_offsets", offsets, (n, 3))
        object.__setattr__(self, "rest_offsets", offsets)

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of joint `name`; ValueError listing the rig's joints when it is absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"joint {name!r} is not in the rig (joints: {', '.join(self.names)})") from None

    def indices(self, names: Sequence[str]) -> np.ndarray:
        return np.array([self.index(n) for n in names], dtype=np.int64)

    def children(self, joint: int) -> list[int]:
        return [i for i, p in enumerate(self.parents) if p == joint]

    def descendants(self, joint: int) -> list[int]:
        """All joints below `joint` (not including it)."""
        out: list[int] = []
        for i in range(joint + 1, self.num_joints):
            p = self.parents[i]
            if p == joint or p in out:
                out.append(i)
        return out

    def rest_positions(self) -> np.ndarray:
        """(J, 3) float64 metres: joint positions of the rest posture in the body frame."""
        eye = np.broadcast_to(np.eye(3), (1, self.num_joints, 3, 3))
        _, pos = forward_kinematics(self, eye, self.rest_offsets[None, 0])
        return pos[0]


def forward_kinematics(
    skeleton: Skeleton,
    local_rotations: np.ndarray,
    root_positions: np.ndarray,
    local_offsets: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Global joint rotations and positions of a batch of postures.

    p_j = p_parent + G_parent @ offset_j,  G_j = G_parent @ R_j.

    Args:
        skeleton: the tree.
        local_rotations: (B, J, 3, 3) float64, local rotation matrices.
        root_positions: (B, 3) float64 metres, world position of the root joint.
        local_offsets: optional (B, J, 3) metres, per-frame offsets replacing the rest
            offsets (BVH joints with position channels); ignored for the root.

    Returns:
        global_rotations (B, J, 3, 3) and positions (B, J, 3) float64 metres, world frame.
    """
    R = np.asarray(local_rotations, dtype=np.float64)
    J = skeleton.num_joints
    check_shape("local_rotations", R, (None, J, 3, 3))
    B = R.shape[0]
    root = np.asarray(root_positions, dtype=np.float64)
    check_shape("root_positions", root, (B, 3))
    offsets = np.broadcast_to(skeleton.rest_offsets, (B, J, 3))
    if local_offsets is not None:
        check_shape("local_offsets", local_offsets, (B, J, 3))
        offsets = np.asarray(local_offsets, dtype=np.float64)
    return _chain(np.asarray(skeleton.parents, dtype=np.int64), R, np.ascontiguousarray(offsets), root)


@njit(cache=True, nogil=True)
def _chain(parents: np.ndarray, R: np.ndarray, offsets: np.ndarray, root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The joint chain of `forward_kinematics`, compiled: the pose stream needs it every
    frame for one posture, where 2 numpy calls per joint cost more than the rest of the
    frame's smoothing (`make bench`, row g)."""
    B, J = R.shape[0], R.shape[1]
    G = np.empty_like(R)
    P = np.empty((B, J, 3))
    for b in range(B):
        G[b, 0] = R[b, 0]
        P[b, 0] = root[b]
        for j in range(1, J):
            p = parents[j]
            for r in range(3):
                for c in range(3):
                    G[b, j, r, c] = (
                        G[b, p, r, 0] * R[b, j, 0, c] + G[b, p, r, 1] * R[b, j, 1, c] + G[b, p, r, 2] * R[b, j, 2, c]
                    )
                P[b, j, r] = P[b, p, r] + (
                    G[b, p, r, 0] * offsets[b, j, 0]
                    + G[b, p, r, 1] * offsets[b, j, 1]
                    + G[b, p, r, 2] * offsets[b, j, 2]
                )
    return G, P


def local_from_global(skeleton: Skeleton, global_rotations: np.ndarray) -> np.ndarray:
    """(B, J, 3, 3) local rotations from global ones: R_j = G_parent^T G_j."""
    G = np.asarray(global_rotations, dtype=np.float64)
    check_shape("global_rotations", G, (None, skeleton.num_joints, 3, 3))
    R = np.empty_like(G)
    R[:, 0] = G[:, 0]
    parents = np.array(skeleton.parents[1:])
    R[:, 1:] = np.swapaxes(G[:, parents], -1, -2) @ G[:, 1:]
    return R


def posture_vectors(local_rotations: np.ndarray, joint_indices: np.ndarray) -> np.ndarray:
    """The paper's posture vectors r_p: Euler angles of the selected joints.

    Args:
        local_rotations: (B, J, 3, 3) float64 local rotations.
        joint_indices: (N_b,) int, which joints form the vector.

    Returns:
        (B, 3 * N_b) float64 radians, angles in `EULER_ORDER` per joint.
    """
    R = np.asarray(local_rotations)
    check_shape("local_rotations", R, (None, None, 3, 3))
    sel = R[:, joint_indices].reshape(-1, 3, 3)
    angles = Rotation.from_matrix(sel).as_euler(EULER_ORDER)
    return angles.reshape(R.shape[0], 3 * len(joint_indices))


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def d1(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Paper eq. 1: the largest absolute angle difference over all rotation parameters.

    We read "(r_ai - r_bi) mod pi" as the difference wrapped onto the circle, |.| <= pi:
    an angle and the same angle plus 2 pi are the same rotation parameter, and a difference
    of 350 degrees is a difference of 10 degrees.

    Args:
        a: (..., D) float64 radians, posture vectors.
        b: (..., D) float64 radians, broadcastable against `a`.

    Returns:
        (...) float64 radians in [0, pi].
    """
    return np.max(np.abs(wrap_angle(np.asarray(a) - np.asarray(b))), axis=-1)


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices to (..., 4) unit quaternions w, x, y, z (w >= 0)."""
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    q = Rotation.from_matrix(flat).as_quat(scalar_first=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(*R.shape[:-2], 4)


def matrix_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions w, x, y, z to (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternions: expected last axis 4 (w, x, y, z), got shape {q.shape}")
    flat = q.reshape(-1, 4)
    return Rotation.from_quat(flat, scalar_first=True).as_matrix().reshape(*q.shape[:-1], 3, 3)
