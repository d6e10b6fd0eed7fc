"""Retargeting recorded motion onto the body's rig.

A joint-name map says which source joint drives each rig joint. Rest poses differ between
skeletons (CMU stands in a T-pose, Bandai-Namco's zero pose lays every bone along X, the
MakeHuman rig stands in an A-pose), so each mapped joint gets a constant alignment
rotation A_j, found once on a reference frame where the rig is posed so that its bones
point the way the source's bones point:

    G_rig_j(t) = G_src_s(j)(t) @ A_j,   A_j = G_src_s(j)(ref)^T @ G_rig_j*(ref).

A bone whose source bone is rigid in its source joint's frame then points the same way in
every frame, and each joint's twist follows the source. On the reference frame, a joint
with several mapped children gets the rotation that best aligns all of them (Kabsch); a
joint with one gets the smallest rotation that aligns it, starting from its parent; an end
joint inherits its parent's. Rig joints without a source keep their rest rotation.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation, Slerp

from estimator.bvh import BvhMotion
from estimator.skeleton import Skeleton, check_shape, forward_kinematics, local_from_global

log = logging.getLogger(__name__)

_MIN_BONE_M = 0.01

# Rig (MakeHuman cmu_mb) joint -> source joint.
_CMU_MB_NAMES = (
    "Hips LHipJoint LeftUpLeg LeftLeg LeftFoot LeftToeBase RHipJoint RightUpLeg RightLeg RightFoot "
    "RightToeBase LowerBack Spine Spine1 Neck Neck1 Head LeftShoulder LeftArm LeftForeArm LeftHand "
    "LeftFingerBase LThumb RightShoulder RightArm RightForeArm RightHand RightFingerBase RThumb"
)
CMU_MOTIONBUILDER_MAP: dict[str, str] = {n: n for n in _CMU_MB_NAMES.split()}
CMU_3DSMAX_MAP: dict[str, str] = {
    "Hips": "Hips",
    "LHipJoint": "LHipJoint",
    "LeftUpLeg": "LeftHip",
    "LeftLeg": "LeftKnee",
    "LeftFoot": "LeftAnkle",
    "LeftToeBase": "LeftToe",
    "RHipJoint": "RHipJoint",
    "RightUpLeg": "RightHip",
    "RightLeg": "RightKnee",
    "RightFoot": "RightAnkle",
    "RightToeBase": "RightToe",
    "LowerBack": "lowerback",
    "Spine": "Chest",
    "Spine1": "Chest2",
    "Neck": "lowerneck",
    "Neck1": "Neck",
    "Head": "Head",
    "LeftShoulder": "LeftCollar",
    "LeftArm": "LeftShoulder",
    "LeftForeArm": "LeftElbow",
    "LeftHand": "LeftWrist",
    "RightShoulder": "RightCollar",
    "RightArm": "RightShoulder",
    "RightForeArm": "RightElbow",
    "RightHand": "RightWrist",
}
BANDAI_NAMCO_MAP: dict[str, str] = {
    "Hips": "Hips",
    "LowerBack": "Spine",
    "Spine1": "Chest",
    "Neck": "Neck",
    "Head": "Head",
    "LeftShoulder": "Shoulder_L",
    "LeftArm": "UpperArm_L",
    "LeftForeArm": "LowerArm_L",
    "LeftHand": "Hand_L",
    "RightShoulder": "Shoulder_R",
    "RightArm": "UpperArm_R",
    "RightForeArm": "LowerArm_R",
    "RightHand": "Hand_R",
    "LeftUpLeg": "UpperLeg_L",
    "LeftLeg": "LowerLeg_L",
    "LeftFoot": "Foot_L",
    "LeftToeBase": "Toes_L",
    "RightUpLeg": "UpperLeg_R",
    "RightLeg": "LowerLeg_R",
    "RightFoot": "Foot_R",
    "RightToeBase": "Toes_R",
}
BUILTIN_MAPS: dict[str, dict[str, str]] = {
    "cmu-motionbuilder": CMU_MOTIONBUILDER_MAP,
    "cmu-3dsmax": CMU_3DSMAX_MAP,
    "bandai-namco": BANDAI_NAMCO_MAP,
}


@dataclass(frozen=True)
class Motion:
    """A posture sequence of the body's rig.

    Attributes:
        local_rotations: (F, J, 3, 3) float64, rig local rotations.
        root_positions: (F, 3) float64 metres, world position of the root (Hips).
        frame_time: seconds per frame.
        source: provenance, e.g. the BVH path.
    """

    local_rotations: np.ndarray
    root_positions: np.ndarray
    frame_time: float
    source: str = ""

    def __post_init__(self) -> None:
        check_shape("Motion.local_rotations", self.local_rotations, (None, None, 3, 3))
        check_shape("Motion.root_positions", self.root_positions, (self.local_rotations.shape[0], 3))
        if not self.frame_time > 0:
            raise ValueError(f"Motion.frame_time must be > 0 s, got {self.frame_time}")

    @property
    def num_frames(self) -> int:
        return int(self.local_rotations.shape[0])

    def resample(self, fps: float) -> Motion:
        """The same motion at `fps` frames per second (slerp of rotations, linear root)."""
        if fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        F, J = self.local_rotations.shape[:2]
        t_src = np.arange(F) * self.frame_time
        duration = t_src[-1]
        t_new = np.arange(int(np.floor(duration * fps + 1e-9)) + 1) / fps
        if F == 1:
            return Motion(self.local_rotations.copy(), self.root_positions.copy(), 1.0 / fps, self.source)
        rots = np.empty((t_new.size, J, 3, 3))
        for j in range(J):
            rots[:, j] = Slerp(t_src, Rotation.from_matrix(self.local_rotations[:, j]))(t_new).as_matrix()
        root = np.stack([np.interp(t_new, t_src, self.root_positions[:, k]) for k in range(3)], axis=1)
        return Motion(rots, root, 1.0 / fps, self.source)


def detect_map(source_names: tuple[str, ...]) -> str:
    """Name of the built-in joint map that fits a source skeleton; ValueError if none."""
    names = set(source_names)
    if {"LeftCollar", "lowerback"} & names or "LeftHip" in names:
        return "cmu-3dsmax"
    if "UpperLeg_L" in names:
        return "bandai-namco"
    if "LeftUpLeg" in names:
        return "cmu-motionbuilder"
    raise ValueError(
        "no built-in joint map fits this skeleton (joints: "
        + ", ".join(source_names)
        + "); pass a YAML joint map: {rig joint: source joint}"
    )


def load_joint_map(path: str | Path) -> dict[str, str]:
    """A user joint map from YAML: a mapping of rig joint name -> source joint name, either
    at the top level or under a `map:` key."""
    data = yaml.safe_load(Path(path).read_text())
    if isinstance(data, dict) and "map" in data:
        data = data["map"]
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise ValueError(f"{path}: a joint map must be a mapping of rig joint name to source joint name")
    return dict(data)


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation R minimising sum |R a_k - b_k|^2 for (K, 3) vector sets."""
    H = a.T @ b
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


def _min_rotation(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction u to direction v."""
    u = u / np.linalg.norm(u)
    v = v / np.linalg.norm(v)
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis), float(np.dot(u, v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(u, [1.0, 0, 0] if abs(u[0]) < 0.9 else [0, 1.0, 0])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def bone_anchors(
    rig: Skeleton, mapped: Mapping[int, int], src_positions: np.ndarray | None = None
) -> dict[int, list[int]]:
    """For each mapped rig joint, its nearest mapped descendants that lie more than 1 cm
    away in the rig's rest posture and, given `src_positions` (Js, 3), in the source too:
    the bones that define its direction, found through unmapped or zero-length joints."""
    rest = rig.rest_positions()
    out: dict[int, list[int]] = {}
    for j in mapped:
        found: list[int] = []
        frontier = rig.children(j)
        while frontier:
            c = frontier.pop()
            long_enough = bool(c in mapped and np.linalg.norm(rest[c] - rest[j]) > _MIN_BONE_M)
            if long_enough and src_positions is not None:
                long_enough = bool(np.linalg.norm(src_positions[mapped[c]] - src_positions[mapped[j]]) > _MIN_BONE_M)
            if long_enough:
                found.append(c)
            else:
                frontier.extend(rig.children(c))
        out[j] = sorted(found)
    return out


def _reference_frame(src_positions: np.ndarray, src: BvhMotion) -> tuple[int, np.ndarray, np.ndarray]:
    """Use the source's rest pose when it stands upright, else its first frame."""
    rest_skel = src.skeleton()
    eye = np.broadcast_to(np.eye(3), (1, len(src.names), 3, 3))
    Gr, Pr = forward_kinematics(rest_skel, eye, rest_skel.rest_offsets[None, 0])
    extent = Pr[0].max(axis=0) - Pr[0].min(axis=0)
    if extent[1] >= 0.8 * extent.max():
        return -1, Gr[0], Pr[0]
    return 0, np.empty(0), src_positions[0]


def retarget(src: BvhMotion, rig: Skeleton, joint_map: Mapping[str, str] | str | None = None) -> Motion:
    """Retarget a BVH recording onto `rig`.

    Args:
        src: the recording (any unit; converted to metres by its `unit_m`).
        rig: the target rig (rest orientations identity), e.g. `Body.skeleton`.
        joint_map: rig joint -> source joint, a built-in map name, or None to detect one.

    Returns:
        The motion in the rig's joints: local rotations, and root positions scaled by the
        ratio of the rig's leg length to the source's, feet put on the floor y = 0.
    """
    if joint_map is None:
        joint_map = detect_map(src.names)
    if isinstance(joint_map, str):
        if joint_map not in BUILTIN_MAPS:
            raise ValueError(f"unknown joint map {joint_map!r}; built-in: {', '.join(BUILTIN_MAPS)}")
        joint_map = BUILTIN_MAPS[joint_map]
    root_name = rig.names[0]
    if root_name not in joint_map:
        raise ValueError(f"joint map must drive the rig's root {root_name!r}")
    mapped: dict[int, int] = {}
    for rj, sj in joint_map.items():
        if sj not in src.names:
            raise ValueError(f"joint map names source joint {sj!r}, absent from {src.source or 'the BVH'}")
        mapped[rig.index(rj)] = src.names.index(sj)

    Gs, Ps = src.forward_kinematics()
    F = Gs.shape[0]
    ref, G_ref_rest, P_ref = _reference_frame(Ps, src)
    G_ref = G_ref_rest if ref < 0 else Gs[0]

    rest = rig.rest_positions()
    anchors = bone_anchors(rig, mapped, P_ref)
    # Rig posture on the reference frame, top-down: rotations G*_j aligning bones.
    G_star = np.empty((rig.num_joints, 3, 3))
    for j in range(rig.num_joints):
        parent = G_star[rig.parents[j]] if j > 0 else np.eye(3)
        if j not in mapped:
            G_star[j] = parent
            continue
        s = mapped[j]
        a = np.array([rest[c] - rest[j] for c in anchors[j]]).reshape(-1, 3)
        b = np.array([P_ref[mapped[c]] - P_ref[s] for c in anchors[j]]).reshape(-1, 3)
        if len(a) >= 2 and np.linalg.matrix_rank(np.cross(a[0], a[1:]).reshape(-1, 3), tol=1e-6) > 0:
            a_n = a / np.linalg.norm(a, axis=1, keepdims=True)
            b_n = b / np.linalg.norm(b, axis=1, keepdims=True)
            G_star[j] = _kabsch(a_n, b_n)
        elif len(a) >= 1:
            G_star[j] = _min_rotation(parent @ a.mean(axis=0), b.mean(axis=0)) @ parent
        else:
            G_star[j] = parent

    G_rig = np.empty((F, rig.num_joints, 3, 3))
    for j in range(rig.num_joints):
        if j in mapped:
            s = mapped[j]
            A = G_ref[s].T @ G_star[j]
            G_rig[:, j] = Gs[:, s] @ A
        else:
            G_rig[:, j] = G_rig[:, rig.parents[j]] if j > 0 else np.eye(3)
    local = local_from_global(rig, G_rig)
    for j in range(rig.num_joints):
        if j not in mapped and j > 0:
            local[:, j] = np.eye(3)  # numerically exact rest rotation

    scale = _leg_length(rig, rest, {j: j for j in range(rig.num_joints)}) / _leg_length(rig, Ps[0], mapped)
    root = Ps[:, mapped[0]] * scale
    _, P_rig = forward_kinematics(rig, local, root)
    feet = [rig.index(n) for n in ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase") if n in rig.names]
    lowest = P_rig[:, feet, 1].min(axis=1)
    rest_lowest = rest[feet, 1].min()
    root[:, 1] += rest_lowest - np.percentile(lowest, 5)
    log.info(
        "retargeted %s: %d frames, scale %.4f, reference %s",
        src.source,
        F,
        scale,
        "rest" if ref < 0 else "frame 0",
    )
    return Motion(local, root, src.frame_time, src.source)


def _leg_length(rig: Skeleton, positions: np.ndarray, mapped: Mapping[int, int]) -> float:
    """Hip-knee-ankle length (metres) of the left leg, in rig or mapped source joints."""
    chain = [rig.index(n) for n in ("LeftUpLeg", "LeftLeg", "LeftFoot")]
    if not all(c in mapped for c in chain):
        raise ValueError("joint map must drive LeftUpLeg, LeftLeg and LeftFoot to scale the motion")
    p = positions[[mapped[c] for c in chain]]
    return float(np.linalg.norm(p[1] - p[0]) + np.linalg.norm(p[2] - p[1]))
