"""The posture dictionary (paper section 2): greedy clustering of recorded postures by d1.

Every prototype differs from every other by more than the threshold in d1; every input
posture is within the threshold of the prototype it was assigned to. The recorded sequence
itself is kept in order, with the prototype each frame was assigned to, for the smooth
motion generation of paper section 6.1.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from estimator.fileformat import load_npz, save_npz
from estimator.retarget import Motion
from estimator.skeleton import Skeleton, check_shape, d1, forward_kinematics, posture_vectors

log = logging.getLogger(__name__)

DICTIONARY_FORMAT_VERSION = 2


def greedy_cluster(
    vectors: np.ndarray, threshold_rad: float, progress: Callable[[int], None] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Greedy clustering: a posture becomes a prototype when its d1 to every prototype so
    far exceeds the threshold; otherwise it joins the nearest prototype.

    Args:
        vectors: (N, D) float64 radians, posture vectors in recording order.
        threshold_rad: radians.
        progress: called with the number of postures done, now and then.

    Returns:
        prototype_rows (P,) int64 indices into `vectors`; labels (N,) int64 prototype index
        (0..P-1) of each posture.
    """
    check_shape("vectors", vectors, (None, None))
    if not threshold_rad > 0:
        raise ValueError(f"threshold must be > 0 radians, got {threshold_rad}")
    N, D = vectors.shape
    protos = np.empty((max(N, 1), D))
    rows: list[int] = []
    labels = np.empty(N, dtype=np.int64)
    for i in range(N):
        if rows:
            dist = d1(protos[: len(rows)], vectors[i])
            k = int(np.argmin(dist))
            if dist[k] <= threshold_rad:
                labels[i] = k
                continue
        protos[len(rows)] = vectors[i]
        labels[i] = len(rows)
        rows.append(i)
        if progress is not None and i % 256 == 0:
            progress(i)
    if progress is not None:
        progress(N)
    return np.array(rows, dtype=np.int64), labels


@dataclass(frozen=True)
class PostureDictionary:
    """Prototype postures of one subject plus the recorded sequence they came from.

    Attributes:
        joint_names: the rig's joints (all of them; rotations are stored for each).
        parents: the rig's parent indices.
        posture_joints: names of the N_b joints whose angles form the posture vectors.
        threshold_rad: clustering threshold (radians).
        rotations: (P, J, 4) float64 local rotations of each prototype, quaternions wxyz.
        vectors: (P, 3 N_b) float64 radians, posture vectors.
        joints_body: (P, J, 3) float64 metres, joint positions in the body frame: world
            axes, the root (Hips) at the origin.
        root_height: (P,) float64 metres, height of the root (Hips) above the floor when the
            prototype was recorded (lower than h_b when the knees bend).
        source_file: (P,) int64 index into `sources`; source_frame: (P,) int64 frame there.
        sources: the recordings, e.g. BVH paths.
        sequence_rotations: (F, J, 4) float64, the recorded sequence in order, wxyz.
        sequence_root: (F, 3) float64 metres, root positions of the sequence.
        sequence_labels: (F,) int64 prototype of each recorded frame.
        sequence_file: (F,) int64 index into `sources` of each recorded frame.
        frame_time: seconds per frame of the sequence.
    """

    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    posture_joints: tuple[str, ...]
    threshold_rad: float
    rotations: np.ndarray
    vectors: np.ndarray
    joints_body: np.ndarray
    root_height: np.ndarray
    source_file: np.ndarray
    source_frame: np.ndarray
    sources: tuple[str, ...]
    sequence_rotations: np.ndarray
    sequence_root: np.ndarray
    sequence_labels: np.ndarray
    sequence_file: np.ndarray
    frame_time: float

    def __post_init__(self) -> None:
        P, J = len(self.rotations), len(self.joint_names)
        check_shape("rotations", self.rotations, (P, J, 4))
        check_shape("vectors", self.vectors, (P, 3 * len(self.posture_joints)))
        check_shape("joints_body", self.joints_body, (P, J, 3))
        check_shape("root_height", self.root_height, (P,))
        check_shape("source_file", self.source_file, (P,))
        check_shape("source_frame", self.source_frame, (P,))
        F = len(self.sequence_rotations)
        check_shape("sequence_rotations", self.sequence_rotations, (F, J, 4))
        check_shape("sequence_root", self.sequence_root, (F, 3))
        check_shape("sequence_labels", self.sequence_labels, (F,))
        check_shape("sequence_file", self.sequence_file, (F,))

    @property
    def num_prototypes(self) -> int:
        return int(self.rotations.shape[0])

    def save(self, path: str | Path) -> None:
        meta = {
            "joint_names": list(self.joint_names),
            "parents": list(self.parents),
            "posture_joints": list(self.posture_joints),
            "threshold_rad": self.threshold_rad,
            "sources": list(self.sources),
            "frame_time": self.frame_time,
        }
        arrays = {k: getattr(self, k) for k in _ARRAY_FIELDS}
        save_npz(path, "vfs-dictionary", DICTIONARY_FORMAT_VERSION, meta, arrays)

    @staticmethod
    def load(path: str | Path) -> PostureDictionary:
        meta, data = load_npz(path, "vfs-dictionary", DICTIONARY_FORMAT_VERSION, "vfs dictionary build")
        missing = set(_ARRAY_FIELDS) - set(data)
        if missing:
            raise ValueError(f"{path}: dictionary lacks arrays {sorted(missing)}; rebuild it")
        return PostureDictionary(
            joint_names=tuple(meta["joint_names"]),
            parents=tuple(meta["parents"]),
            posture_joints=tuple(meta["posture_joints"]),
            threshold_rad=float(meta["threshold_rad"]),
            sources=tuple(meta["sources"]),
            frame_time=float(meta["frame_time"]),
            **{k: data[k] for k in _ARRAY_FIELDS},
        )


_ARRAY_FIELDS = (
    "rotations",
    "vectors",
    "joints_body",
    "root_height",
    "source_file",
    "source_frame",
    "sequence_rotations",
    "sequence_root",
    "sequence_labels",
    "sequence_file",
)


def build_dictionary(
    skeleton: Skeleton,
    motions: Sequence[Motion],
    posture_joints: Sequence[str],
    threshold_rad: float,
    progress: Callable[[int], None] | None = None,
) -> PostureDictionary:
    """Cluster the postures of `motions` (all at one frame rate) into a dictionary.

    Args:
        skeleton: the body's rig the motions are expressed in.
        motions: recordings in order; their frames are concatenated.
        posture_joints: the N_b joints whose angles form the posture vectors.
        threshold_rad: d1 threshold (the paper: 7 degrees).
        progress: see `greedy_cluster`.
    """
    from estimator.skeleton import quat_wxyz_from_matrix

    if not motions:
        raise ValueError("no motions given: a dictionary needs at least one recording")
    rates = {round(m.frame_time, 9) for m in motions}
    if len(rates) > 1:
        raise ValueError(f"motions have different frame times {sorted(rates)}; resample them to one rate first")
    J = skeleton.num_joints
    for m in motions:
        if m.local_rotations.shape[1] != J:
            raise ValueError(f"{m.source}: motion has {m.local_rotations.shape[1]} joints, rig has {J}")
    R = np.concatenate([m.local_rotations for m in motions])
    root = np.concatenate([m.root_positions for m in motions])
    file_idx = np.concatenate([np.full(m.num_frames, i, dtype=np.int64) for i, m in enumerate(motions)])
    frame_idx = np.concatenate([np.arange(m.num_frames, dtype=np.int64) for m in motions])
    idx = skeleton.indices(posture_joints)
    vectors = posture_vectors(R, idx)
    rows, labels = greedy_cluster(vectors, threshold_rad, progress)
    _, P_body = forward_kinematics(skeleton, R[rows], np.zeros((rows.size, 3)))
    quats = quat_wxyz_from_matrix(R)
    return PostureDictionary(
        joint_names=skeleton.names,
        parents=skeleton.parents,
        posture_joints=tuple(posture_joints),
        threshold_rad=float(threshold_rad),
        rotations=quats[rows],
        vectors=vectors[rows],
        joints_body=P_body,
        root_height=root[rows, 1].copy(),
        source_file=file_idx[rows],
        source_frame=frame_idx[rows],
        sources=tuple(m.source for m in motions),
        sequence_rotations=quats,
        sequence_root=root,
        sequence_labels=labels,
        sequence_file=file_idx,
        frame_time=motions[0].frame_time,
    )


def for_body(dictionary: PostureDictionary, skeleton: Skeleton, hb_ratio: float) -> PostureDictionary:
    """The dictionary's postures on another body of the same rig: the prototypes' joints
    from `skeleton` (body frame), the recorded hip heights scaled by `hb_ratio` (the new
    body's standing hip height over the old one's). The joint angles are unchanged."""
    from dataclasses import replace

    from estimator.skeleton import matrix_from_quat_wxyz

    if tuple(skeleton.names) != tuple(dictionary.joint_names):
        raise ValueError("the dictionary was built for another rig than this skeleton's")
    if not hb_ratio > 0:
        raise ValueError(f"hb_ratio must be > 0, got {hb_ratio}")
    R = matrix_from_quat_wxyz(dictionary.rotations)
    _, joints = forward_kinematics(skeleton, R, np.zeros((len(R), 3)))
    root = dictionary.sequence_root.copy()
    root[:, 1] *= hb_ratio
    return replace(dictionary, joints_body=joints, root_height=dictionary.root_height * hb_ratio, sequence_root=root)
