"""The pose as a humanoid rig sees it: our `cmu_mb` joints as Unity `HumanBodyBones`, in
the coordinate frames of the tools that receive it (Unity and Unreal).

A humanoid bone's transform is taken relative to its nearest ancestor that is a humanoid
bone too: the rig's joints with no humanoid counterpart (LHipJoint, RHipJoint: at the hips,
no offset of their own; Neck1: between Neck and Head) are folded into their children, so
every carried joint keeps its world position and rotation exactly.

Frames (docs/stream.md has a worked example):

* ours: right-handed, metres, +Y up, the body faces +Z, its left is +X;
* Unity: left-handed, metres, +Y up, +Z forward, +X right: the same scene with x mirrored,
  p = (-x, y, z), and a rotation R becomes M R M with M = diag(-1, 1, 1) (as a quaternion:
  (w, x, -y, -z));
* Unreal: left-handed, centimetres, +Z up, +X forward, +Y right: p = 100 (z, -x, y), a
  rotation R becomes M R M^T.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator.skeleton import Skeleton, check_shape, forward_kinematics, matrix_from_quat_wxyz, quat_wxyz_from_matrix

#: cmu_mb joint -> Unity HumanBodyBones name. Joints not listed are folded into their children.
HUMANOID_BONES: dict[str, str] = {
    "Hips": "Hips",
    "LowerBack": "Spine",
    "Spine": "Chest",
    "Spine1": "UpperChest",
    "Neck": "Neck",
    "Head": "Head",
    "LeftUpLeg": "LeftUpperLeg",
    "LeftLeg": "LeftLowerLeg",
    "LeftFoot": "LeftFoot",
    "LeftToeBase": "LeftToes",
    "RightUpLeg": "RightUpperLeg",
    "RightLeg": "RightLowerLeg",
    "RightFoot": "RightFoot",
    "RightToeBase": "RightToes",
    "LeftShoulder": "LeftShoulder",
    "LeftArm": "LeftUpperArm",
    "LeftForeArm": "LeftLowerArm",
    "LeftHand": "LeftHand",
    "LThumb": "LeftThumbProximal",
    "LeftFingerBase": "LeftIndexProximal",
    "LeftHandFinger1": "LeftIndexIntermediate",
    "RightShoulder": "RightShoulder",
    "RightArm": "RightUpperArm",
    "RightForeArm": "RightLowerArm",
    "RightHand": "RightHand",
    "RThumb": "RightThumbProximal",
    "RightFingerBase": "RightIndexProximal",
    "RightHandFinger1": "RightIndexIntermediate",
}


#: The hierarchy of the humanoid bones carried (bone -> parent; Hips: none), what a
#: receiver needs to chain the local transforms; `HumanoidRig.of` gives it for our rig.
HUMANOID_PARENTS: dict[str, str | None] = {
    "Hips": None,
    "LeftUpperLeg": "Hips",
    "LeftLowerLeg": "LeftUpperLeg",
    "LeftFoot": "LeftLowerLeg",
    "LeftToes": "LeftFoot",
    "Spine": "Hips",
    "Chest": "Spine",
    "UpperChest": "Chest",
    "LeftShoulder": "UpperChest",
    "LeftUpperArm": "LeftShoulder",
    "LeftLowerArm": "LeftUpperArm",
    "LeftHand": "LeftLowerArm",
    "LeftThumbProximal": "LeftHand",
    "LeftIndexProximal": "LeftHand",
    "LeftIndexIntermediate": "LeftIndexProximal",
    "Neck": "UpperChest",
    "Head": "Neck",
    "RightShoulder": "UpperChest",
    "RightUpperArm": "RightShoulder",
    "RightLowerArm": "RightUpperArm",
    "RightHand": "RightLowerArm",
    "RightThumbProximal": "RightHand",
    "RightIndexProximal": "RightHand",
    "RightIndexIntermediate": "RightIndexProximal",
    "RightUpperLeg": "Hips",
    "RightLowerLeg": "RightUpperLeg",
    "RightFoot": "RightLowerLeg",
    "RightToes": "RightFoot",
}


@dataclass(frozen=True)
class Frame:
    """A target coordinate frame: `axes` (3, 3) maps our coordinates to its (p' = scale *
    axes @ p); rotations become axes @ R @ axes^T."""

    name: str
    axes: np.ndarray
    scale: float


#: Our own frame (metres, right-handed, Y up).
OURS = Frame("ours", np.eye(3), 1.0)
#: Unity's (metres, left-handed, Y up, Z forward, X right).
UNITY = Frame("unity", np.diag([-1.0, 1.0, 1.0]), 1.0)
#: Unreal's (centimetres, left-handed, Z up, X forward, Y right).
UNREAL = Frame("unreal", np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), 100.0)


@dataclass(frozen=True)
class HumanoidRig:
    """The humanoid bones of a skeleton, parents before children.

    Attributes:
        joints: (B,) indices into the skeleton of the carried joints.
        names: (B,) their HumanBodyBones names.
        parents: (B,) index into `joints` of each bone's humanoid parent (-1 for Hips).
    """

    joints: np.ndarray
    names: tuple[str, ...]
    parents: tuple[int, ...]

    @staticmethod
    def of(skeleton: Skeleton, bones: dict[str, str] = HUMANOID_BONES) -> HumanoidRig:
        """The rig of the skeleton's joints named in `bones` (ValueError for a name that is
        not a joint, or a root that is not carried)."""
        unknown = [n for n in bones if n not in skeleton.names]
        if unknown:
            raise ValueError(f"humanoid bones {unknown} are not joints of the rig ({len(skeleton.names)} joints)")
        if skeleton.names[0] not in bones:
            raise ValueError(f"the rig's root {skeleton.names[0]!r} must be carried")
        joints = [j for j, n in enumerate(skeleton.names) if n in bones]
        position = {j: k for k, j in enumerate(joints)}
        parents = []
        for j in joints:
            p = skeleton.parents[j]
            while p >= 0 and p not in position:
                p = skeleton.parents[p]
            parents.append(-1 if p < 0 else position[p])
        return HumanoidRig(np.array(joints), tuple(bones[skeleton.names[j]] for j in joints), tuple(parents))

    def local_transforms(
        self, skeleton: Skeleton, rotations: np.ndarray, root_position: np.ndarray, frame: Frame = OURS
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each bone's position (B, 3) and rotation (B, 4) wxyz relative to its humanoid
        parent (Hips: relative to the world origin), in `frame`'s axes and units.

        Args:
            rotations: (J, 4) wxyz local joint rotations of the skeleton (our rig).
            root_position: (3,) metres, world, the root joint's position.
        """
        check_shape("rotations", rotations, (skeleton.num_joints, 4))
        check_shape("root_position", root_position, (3,))
        R_world, p_world = forward_kinematics(
            skeleton, matrix_from_quat_wxyz(rotations)[None], np.asarray(root_position, dtype=np.float64)[None]
        )
        R = R_world[0][self.joints]
        p = p_world[0][self.joints]
        parent = np.array(self.parents)
        R_parent = np.where((parent < 0)[:, None, None], np.eye(3), R[np.maximum(parent, 0)])
        p_parent = np.where((parent < 0)[:, None], 0.0, p[np.maximum(parent, 0)])
        R_local = np.einsum("bji,bjk->bik", R_parent, R)  # R_parent^T @ R
        p_local = np.einsum("bji,bj->bi", R_parent, p - p_parent)
        A = frame.axes
        return frame.scale * p_local @ A.T, quat_wxyz_from_matrix(A @ R_local @ A.T)

    def world_positions(self, positions: np.ndarray, rotations: np.ndarray, frame: Frame = OURS) -> np.ndarray:
        """(B, 3) metres, our world frame: the bones' positions rebuilt from what
        `local_transforms` gave in `frame` (what a receiver does), converted back."""
        A = frame.axes
        R_local = A.T @ matrix_from_quat_wxyz(np.asarray(rotations, dtype=np.float64)) @ A
        p_local = np.asarray(positions, dtype=np.float64) @ A / frame.scale
        R_world = np.empty_like(R_local)
        p_world = np.empty_like(p_local)
        for b, parent in enumerate(self.parents):
            if parent < 0:
                R_world[b], p_world[b] = R_local[b], p_local[b]
            else:
                R_world[b] = R_world[parent] @ R_local[b]
                p_world[b] = p_world[parent] + R_world[parent] @ p_local[b]
        return p_world


def received_world_positions(bones: dict[str, tuple[np.ndarray, np.ndarray]], frame: Frame) -> dict[str, np.ndarray]:
    """What a receiver rebuilds: bone name -> (3,) metres, our world frame, from bone name ->
    (local position (3,), local rotation (4,) wxyz) in `frame`, chained along
    `HUMANOID_PARENTS` (bones whose chain to Hips is incomplete are left out)."""
    names = [n for n in HUMANOID_PARENTS if n in bones and _chained(n, bones)]  # parents first
    if not names:
        return {}
    rig = HumanoidRig(
        np.arange(len(names)),
        tuple(names),
        tuple(-1 if HUMANOID_PARENTS[n] is None else names.index(str(HUMANOID_PARENTS[n])) for n in names),
    )
    positions = np.array([bones[n][0] for n in names])
    rotations = np.array([bones[n][1] for n in names])
    world = rig.world_positions(positions, rotations, frame)
    return dict(zip(names, world, strict=True))


def _chained(name: str, bones: dict[str, tuple[np.ndarray, np.ndarray]]) -> bool:
    parent = HUMANOID_PARENTS[name]
    while parent is not None:
        if parent not in bones:
            return False
        parent = HUMANOID_PARENTS[parent]
    return True
