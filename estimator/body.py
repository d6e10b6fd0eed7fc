"""The subject's skinned body: meshes, rig, skin weights, linear blend skinning.

A body holds two meshes of one rig: `full` (the MakeHuman base mesh, for rendering
footage) and `match` (decimated to about 2000 faces as in the paper, for candidate
silhouettes), both with skin weights. Body frame: metres, Y up, the body faces +Z, its left
is +X, feet on the floor y = 0 in the rest posture, the hips above the origin.

`build_body` needs the MakeHuman data shipped in the `anny` wheel and the `body-models`
package; where that data comes from is the caller's business (see `app.cache`).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit, prange

from estimator.fileformat import load_npz, save_npz
from estimator.skeleton import Skeleton, check_shape, forward_kinematics

log = logging.getLogger(__name__)

BODY_FORMAT_VERSION = 1


@dataclass(frozen=True)
class Phenotype:
    """Shape controls of the MakeHuman/anny model, each in [0, 1] (0.5 = average).

    gender: 0 female .. 1 male; age: 0 young .. 1 old (0.5 is about 25 years); muscle,
    weight, height, proportions: 0 low .. 1 high.
    """

    gender: float = 0.0
    age: float = 0.5
    muscle: float = 0.5
    weight: float = 0.5
    height: float = 0.5
    proportions: float = 0.5

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"phenotype {k} must be in [0, 1], got {v}")

    def as_array(self) -> np.ndarray:
        return np.array(
            [self.gender, self.age, self.muscle, self.weight, self.height, self.proportions], dtype=np.float32
        )


@dataclass(frozen=True)
class SkinnedMesh:
    """A triangle mesh bound to the rig.

    Attributes:
        vertices: (V, 3) float64 metres, body frame, rest posture.
        faces: (F, 3) int32 vertex indices, counter-clockwise seen from outside.
        weights: (V, J) float64 skin weights, rows summing to 1 (renormalised on creation).
    """

    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    # Made from `weights` (`skin`'s kernel): each vertex's non-zero weights and their joints.
    _influence_joints: np.ndarray = field(init=False, repr=False, compare=False)
    _influence_weights: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64)
        f = np.asarray(self.faces, dtype=np.int32)
        w = np.asarray(self.weights, dtype=np.float64)
        check_shape("SkinnedMesh.vertices", v, (None, 3))
        check_shape("SkinnedMesh.faces", f, (None, 3))
        check_shape("SkinnedMesh.weights", w, (v.shape[0], None))
        if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
            raise ValueError("SkinnedMesh.faces index vertices that do not exist")
        if not np.allclose(w.sum(axis=1), 1.0, atol=1e-3):
            raise ValueError("SkinnedMesh.weights rows must sum to 1")
        w = w / w.sum(axis=1, keepdims=True)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "weights", w)
        # In joint order, padded with zero weights: skinning sums a handful per vertex
        # instead of testing all J.
        most = max(int((w != 0.0).sum(axis=1).max(initial=0)), 1)
        order = np.argsort(w == 0.0, axis=1, kind="stable")[:, :most]
        object.__setattr__(self, "_influence_joints", np.ascontiguousarray(order, dtype=np.int64))
        object.__setattr__(self, "_influence_weights", np.ascontiguousarray(np.take_along_axis(w, order, axis=1)))

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])


@dataclass(frozen=True)
class Body:
    """A subject's body: rig, full and matching meshes, and the standing body-centre height.

    Attributes:
        skeleton: the cmu_mb rig; rest orientations are the identity.
        full: full-resolution mesh (rendering footage).
        match: decimated mesh (candidate silhouettes).
        phenotype: the shape it was built with.
        hb: metres, height of the body centre (the Hips joint) standing; the plane H.
        source: provenance (model, rig, data version).
    """

    skeleton: Skeleton
    full: SkinnedMesh
    match: SkinnedMesh
    phenotype: Phenotype
    hb: float
    source: str = ""

    def __post_init__(self) -> None:
        J = self.skeleton.num_joints
        for name, mesh in (("full", self.full), ("match", self.match)):
            if mesh.weights.shape[1] != J:
                raise ValueError(f"Body.{name}: weights have {mesh.weights.shape[1]} joints, rig has {J}")
        if not 0.3 < self.hb < 2.0:
            raise ValueError(f"Body.hb must be a plausible hip height in metres, got {self.hb}")

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.skeleton.names

    def save(self, path: str | Path) -> None:
        """Write the body as one .npz file (meshes, weights, rig, metadata)."""
        meta = {
            "joint_names": list(self.skeleton.names),
            "parents": list(self.skeleton.parents),
            "phenotype": asdict(self.phenotype),
            "hb": self.hb,
            "source": self.source,
        }
        arrays = {"rest_offsets": self.skeleton.rest_offsets}
        for name, mesh in (("full", self.full), ("match", self.match)):
            arrays |= {f"{name}_vertices": mesh.vertices, f"{name}_faces": mesh.faces, f"{name}_weights": mesh.weights}
        save_npz(path, "vfs-body", BODY_FORMAT_VERSION, meta, arrays)

    @staticmethod
    def load(path: str | Path) -> Body:
        """Read a body written by `save`; ValueError when the file is not one."""
        meta, data = load_npz(path, "vfs-body", BODY_FORMAT_VERSION, "vfs body build")
        skel = Skeleton(tuple(meta["joint_names"]), tuple(meta["parents"]), data["rest_offsets"])
        return Body(
            skeleton=skel,
            full=SkinnedMesh(data["full_vertices"], data["full_faces"], data["full_weights"]),
            match=SkinnedMesh(data["match_vertices"], data["match_faces"], data["match_weights"]),
            phenotype=Phenotype(**meta["phenotype"]),
            hb=float(meta["hb"]),
            source=str(meta.get("source", "")),
        )


def skinning_transforms(
    skeleton: Skeleton, local_rotations: np.ndarray, root_positions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint affine maps from rest to posed space: x' = A_j x + b_j.

    Args:
        local_rotations: (B, J, 3, 3) float64.
        root_positions: (B, 3) float64 metres, world position of the root joint.

    Returns:
        A (B, J, 3, 3) and b (B, J, 3) metres.
    """
    G, P = forward_kinematics(skeleton, local_rotations, root_positions)
    rest = skeleton.rest_positions()
    b = P - np.einsum("bjik,jk->bji", G, rest)
    return G, b


def skin(mesh: SkinnedMesh, skeleton: Skeleton, local_rotations: np.ndarray, root_positions: np.ndarray) -> np.ndarray:
    """Linear blend skinning of a batch of postures.

    Args:
        mesh: the mesh to deform.
        skeleton: its rig.
        local_rotations: (B, J, 3, 3) float64.
        root_positions: (B, 3) float64 metres, world position of the root (Hips).

    Returns:
        (B, V, 3) float64 metres, world frame.
    """
    A, b = skinning_transforms(skeleton, local_rotations, root_positions)
    check_shape("mesh.weights", mesh.weights, (mesh.vertices.shape[0], A.shape[1]))
    out = np.empty((A.shape[0], mesh.vertices.shape[0], 3))
    _blend_skin(
        mesh._influence_joints,
        mesh._influence_weights,
        np.ascontiguousarray(mesh.vertices, dtype=np.float64),
        np.ascontiguousarray(A),
        np.ascontiguousarray(b),
        out,
    )
    return out


@njit(cache=True, nogil=True, parallel=True)
def _blend_skin(
    joints: np.ndarray, weights: np.ndarray, vertices: np.ndarray, A: np.ndarray, b: np.ndarray, out: np.ndarray
) -> None:
    """out[k, v] = sum_i weights[v, i] (A[k, j] vertices[v] + b[k, j]), j = joints[v, i],
    over each vertex's non-zero weights in joint order, posture by posture on every core.
    Compiled because numpy's batched 3x3 products per vertex cost more than the silhouettes
    they are drawn for (the postures beyond the dictionary are skinned on every posture
    frame)."""
    B = A.shape[0]
    V, K = joints.shape
    for k in prange(B):
        for v in range(V):
            m00 = m01 = m02 = m10 = m11 = m12 = m20 = m21 = m22 = t0 = t1 = t2 = 0.0
            for i in range(K):
                w = weights[v, i]
                if w != 0.0:
                    j = joints[v, i]
                    m00 += w * A[k, j, 0, 0]
                    m01 += w * A[k, j, 0, 1]
                    m02 += w * A[k, j, 0, 2]
                    m10 += w * A[k, j, 1, 0]
                    m11 += w * A[k, j, 1, 1]
                    m12 += w * A[k, j, 1, 2]
                    m20 += w * A[k, j, 2, 0]
                    m21 += w * A[k, j, 2, 1]
                    m22 += w * A[k, j, 2, 2]
                    t0 += w * b[k, j, 0]
                    t1 += w * b[k, j, 1]
                    t2 += w * b[k, j, 2]
            x, y, z = vertices[v, 0], vertices[v, 1], vertices[v, 2]
            out[k, v, 0] = m00 * x + m01 * y + m02 * z + t0
            out[k, v, 1] = m10 * x + m11 * y + m12 * z + t1
            out[k, v, 2] = m20 * x + m21 * y + m22 * z + t2


# --------------------------------------------------------------------------- building


def _largest_component(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of kept vertices and the re-indexed faces of the largest connected part."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    comps = trimesh.graph.connected_components(mesh.face_adjacency, min_len=1)
    biggest = max(comps, key=len)
    keep_faces = faces[np.sort(biggest)]
    keep_v = np.unique(keep_faces)
    remap = np.full(vertices.shape[0], -1, dtype=np.int64)
    remap[keep_v] = np.arange(keep_v.size)
    return keep_v, remap[keep_faces]


def decimate(mesh: SkinnedMesh, target_faces: int) -> SkinnedMesh:
    """Quadric decimation to about `target_faces` faces, skin weights carried over from the
    nearest original vertex (decimated vertices stay on the surface, so the nearest
    original vertex lies on the same body part)."""
    import fast_simplification
    from scipy.spatial import cKDTree

    if target_faces >= mesh.num_faces:
        return mesh
    if target_faces < 100:
        raise ValueError(f"target_faces must be >= 100 to keep a body shape, got {target_faces}")
    reduction = 1.0 - target_faces / mesh.num_faces
    v, f = fast_simplification.simplify(mesh.vertices, mesh.faces, target_reduction=reduction)
    used = np.unique(f)
    remap = np.full(v.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    v, f = v[used], remap[f]
    _, nearest = cKDTree(mesh.vertices).query(v)
    return SkinnedMesh(v, f.astype(np.int32), mesh.weights[nearest])


class PhenotypeModel:
    """The MakeHuman/anny model and its cmu_mb rig, loaded once for many phenotypes.

    `geometry(phenotype)` is the rest shape of one phenotype in the body frame, in about the
    time of the model's identity (milliseconds): what a phenotype search scores many times.
    `body(phenotype)` builds the whole Body (decimation included: seconds).

    Args:
        model_path: a folder holding `data/mpfb2/` from the anny wheel.
    """

    def __init__(self, model_path: str | Path) -> None:
        from body_models import create_model

        self._model: Any = create_model("anny", model_path=str(model_path), rig="cmu_mb")
        faces = np.asarray(self._model._skinning_triangles, dtype=np.int64)
        self.names = tuple(self._model.joint_names)
        self.parents = tuple(int(p) for p in self._model.parents)
        verts, _ = self._identity(Phenotype())
        # Keep the skin surface; eyes and mouth parts are separate pieces inside the head.
        # Connectivity only: the same vertices for every phenotype.
        self.kept_vertices, faces = _largest_component(verts, faces)
        self.faces = faces.astype(np.int32)
        weights = np.asarray(self._model.skin_weights, dtype=np.float64)[self.kept_vertices]
        self.weights = weights / weights.sum(axis=1, keepdims=True)

    def _identity(self, phenotype: Phenotype) -> tuple[np.ndarray, np.ndarray]:
        identity = self._model.prepare_identity(phenotype.as_array())
        # anny is Z up, facing -Y, left +X; ours is Y up, facing +Z: (x, y, z) -> (x, z, -y).
        to_ours = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
        verts = np.asarray(identity["rest_vertices"], dtype=np.float64) @ to_ours.T
        joints = np.asarray(identity["rest_skeleton_transforms"], dtype=np.float64)[:, :3, 3] @ to_ours.T
        return verts, joints

    def geometry(self, phenotype: Phenotype) -> tuple[np.ndarray, Skeleton]:
        """(V, 3) metres, the full mesh's kept vertices at rest, and the rig, in the body
        frame (feet on the floor, hips above the origin). Vertex k is the same point of the
        body for every phenotype."""
        verts, joints = self._identity(phenotype)
        verts = verts[self.kept_vertices]
        shift = np.array([-joints[0, 0], -verts[:, 1].min(), -joints[0, 2]])
        verts = verts + shift
        joints = joints + shift
        offsets = joints.copy()
        offsets[1:] = joints[1:] - joints[np.array(self.parents[1:])]
        return verts, Skeleton(self.names, self.parents, offsets)

    def body(self, phenotype: Phenotype, match_faces: int = 2000) -> Body:
        """The phenotype's Body: the full mesh and one decimated to about `match_faces`
        faces for candidate silhouettes (module docstring)."""
        verts, skeleton = self.geometry(phenotype)
        full = SkinnedMesh(verts, self.faces, self.weights)
        match = decimate(full, match_faces)
        hb = float(skeleton.rest_offsets[0, 1])
        log.info(
            "built body: %d vertices / %d faces full, %d / %d matching, hb = %.3f m",
            full.num_vertices,
            full.num_faces,
            match.num_vertices,
            match.num_faces,
            hb,
        )
        return Body(skeleton, full, match, phenotype, hb, source="anny-0.6.2 mpfb2 cmu_mb")


def build_body(model_path: str | Path, phenotype: Phenotype, match_faces: int = 2000) -> Body:
    """Build a phenotype-shaped body from the MakeHuman base mesh and its cmu_mb rig.

    Args:
        model_path: a folder holding `data/mpfb2/` from the anny wheel.
        phenotype: shape controls.
        match_faces: face count of the decimated matching mesh.

    Returns:
        The body in the body frame (module docstring).
    """
    return PhenotypeModel(model_path).body(phenotype, match_faces)


def body_cache_key(phenotype: Phenotype, match_faces: int) -> str:
    """A stable file stem for a cached body built with these settings."""
    p: dict[str, Any] = asdict(phenotype)
    parts = "_".join(f"{k[0]}{round(float(v) * 1000):04d}" for k, v in p.items())
    return f"body_v{BODY_FORMAT_VERSION}_{parts}_f{match_faces}"
