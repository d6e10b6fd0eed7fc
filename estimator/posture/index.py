"""The search index: everything the posture fit derives once from a body and a dictionary.

`Pipeline` used to derive these in its constructor: the matching meshes posed in every
prototype (the costly part: one skinning per prototype and mesh), the cylinder that holds
each prototype, the prototypes' headings, what followed each prototype in her recordings,
the coarse clusters of the whole-dictionary pass and the recorded sequence's posture
vectors for the playback. Built once (`SearchIndex.build`), it can be saved beside the
dictionary (`save`, `load`) so that a show starts without building it again; its
`fingerprint` says which body, dictionary and settings it was built from.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from estimator.body import Body, SkinnedMesh, decimate, skin
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.fileformat import load_npz, save_npz
from estimator.heading import root_heading, turn_about_vertical
from estimator.posture.limbs import limb_chains, limb_shapes, spread_limbs
from estimator.posture.render import SilhouetteRenderer, make_renderer
from estimator.posture.render.fused import FusedScorer, LimbFaces
from estimator.posture.search import coarse_clusters, successor_table
from estimator.skeleton import matrix_from_quat_wxyz, posture_vectors

INDEX_FORMAT = "vfs-search-index"
INDEX_FORMAT_VERSION = 1


def prototype_vertices(
    body: Body, dictionary: PostureDictionary, batch: int = 64, mesh: SkinnedMesh | None = None
) -> np.ndarray:
    """(P, V, 3) float32 metres: the matching mesh (or `mesh`, skinned to the body's
    skeleton) posed in every prototype, root at the origin (body frame). Precomputed once
    so that no skinning happens per frame."""
    mesh = body.match if mesh is None else mesh
    P = dictionary.num_prototypes
    out = np.empty((P, mesh.num_vertices, 3), np.float32)
    for a in range(0, P, batch):
        R = matrix_from_quat_wxyz(dictionary.rotations[a : a + batch])
        out[a : a + batch] = skin(mesh, body.skeleton, R, np.zeros((R.shape[0], 3)))
    return out


@dataclass(frozen=True)
class MatchingMesh:
    """A mesh candidate silhouettes are drawn with: its faces (F, 3), its prototype vertices
    (P, V, 3) float32 (body frame), the fused scorer (raster renderer with `search.fused`,
    else None) and the renderer of the unfused path."""

    faces: np.ndarray
    proto_vertices: np.ndarray
    fused: FusedScorer | None
    renderer: SilhouetteRenderer

    @staticmethod
    def of(faces: np.ndarray, proto_vertices: np.ndarray, config: EstimatorConfig) -> MatchingMesh:
        """The mesh of `faces` (F, 3) posed as `proto_vertices` (P, V, 3) float32, with the
        scorers `config` asks for."""
        fused = config.renderer == "raster" and config.search.fused
        return MatchingMesh(
            faces,
            proto_vertices,
            FusedScorer(faces, proto_vertices) if fused else None,
            make_renderer(config.renderer, faces),
        )


def _decimated(mesh: SkinnedMesh, faces: int) -> SkinnedMesh:
    """`mesh` decimated to about `faces` faces; `mesh` itself for 0 or no fewer faces."""
    return mesh if faces == 0 else decimate(mesh, faces)


def _checked_refine_joints(body: Body, config: EstimatorConfig) -> np.ndarray:
    unknown = [n for n in config.beyond.refine_joints if n not in body.skeleton.names]
    if unknown:
        raise ValueError(
            f"beyond.refine_joints: {unknown} are not joints of the body's rig; its joints: {body.skeleton.names}"
        )
    return body.skeleton.indices(config.beyond.refine_joints)


def _digest(h: Any, *arrays: np.ndarray) -> None:
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())


def index_fingerprint(body: Body, dictionary: PostureDictionary, config: EstimatorConfig) -> str:
    """A hex digest of what a search index is built from: the body's rig and matching mesh,
    the dictionary's postures and recorded sequence, and the settings that shape the index."""
    h = hashlib.sha256()
    h.update(json.dumps([INDEX_FORMAT, INDEX_FORMAT_VERSION, body.skeleton.names]).encode())
    _digest(
        h,
        np.array(body.skeleton.parents),
        body.skeleton.rest_offsets,
        body.match.vertices,
        body.match.faces,
        body.match.weights,
    )
    _digest(
        h,
        dictionary.rotations,
        dictionary.joints_body,
        dictionary.root_height,
        dictionary.sequence_rotations,
        dictionary.sequence_labels,
        dictionary.sequence_file,
    )
    settings = {
        "renderer": config.renderer,
        "fused": config.search.fused,
        "matching_faces": config.search.matching_faces,
        "successor_s": config.search.successor_s,
        "max_successors": config.search.max_successors,
        "frame_time": dictionary.frame_time,
        "posture_joints": list(dictionary.posture_joints),
        "rep_faces": config.global_pass.rep_faces,
        "clusters": config.global_pass.clusters,
        "cluster_min": config.global_pass.cluster_min,
    }
    h.update(json.dumps(settings, sort_keys=True).encode())
    return h.hexdigest()


@dataclass(frozen=True)
class SearchIndex:
    """What the posture fit derives once from a body, a dictionary and the settings.

    Attributes:
        fingerprint: `index_fingerprint` of what it was built from.
        match_mesh: the matching mesh candidates are drawn with (the body's, decimated to
            `search.matching_faces`); postures that are no prototype are skinned from it.
        mesh: `match_mesh` posed in every prototype, with its scorers.
        rep_mesh: the coarser mesh the whole-dictionary pass ranks its representatives with
            (`mesh` itself with `global_pass.rep_faces` 0).
        proto_radius: (P,) metres, horizontal radius about the root of each posed prototype.
        proto_y_range: (P, 2) metres, lowest and highest vertex height about the root.
        proto_heading: (P,) radians, heading of each prototype's root (estimator/heading.py).
        posture_joints: (N_b,) indices of the dictionary's posture joints in the rig.
        sequence_vectors: (F, 3 N_b) radians, posture vectors of the recorded sequence (playback).
        successors: per prototype, (<= max_successors,) prototypes that followed it.
        cluster_reps: (k,) prototype index of each cluster's representative.
        cluster_labels: (P,) cluster of each prototype.
        arm_chains: per arm, the indices of its joints (estimator/posture/limbs.py).
        arm_shapes: per arm, (P, 3 n) metres, its joints in each prototype relative to
            the shoulder's parent (`limb_shapes`).
        arm_spread: per arm, (<= beyond.arm_spread,) prototypes whose arms are spread over
            all of the dictionary's (`spread_limbs`).
        arm_faces: per arm, the matching mesh's faces split into those the arm moves and
            the others (`LimbFaces`), so that an arm's variants draw only the arm.
        refine_joints: (n,) indices of `beyond.refine_joints`.
        initial_prototype: the recording's first posture (the show's standing start).
    """

    fingerprint: str
    match_mesh: SkinnedMesh
    mesh: MatchingMesh
    rep_mesh: MatchingMesh
    proto_radius: np.ndarray
    proto_y_range: np.ndarray
    proto_heading: np.ndarray
    posture_joints: np.ndarray
    sequence_vectors: np.ndarray
    successors: list[np.ndarray]
    cluster_reps: np.ndarray
    cluster_labels: np.ndarray
    arm_chains: list[np.ndarray]
    arm_shapes: list[np.ndarray]
    arm_spread: list[np.ndarray]
    arm_faces: list[LimbFaces]
    refine_joints: np.ndarray
    initial_prototype: int

    @staticmethod
    def build(body: Body, dictionary: PostureDictionary, config: EstimatorConfig) -> SearchIndex:
        """Derive the index (seconds for a dictionary of thousands: one skinning per
        prototype and mesh, and the clustering)."""
        _check_rig(body, dictionary)
        refine = _checked_refine_joints(body, config)
        # The raster renderer's silhouettes are scored without leaving compiled code.
        match = _decimated(body.match, config.search.matching_faces)
        mesh = MatchingMesh.of(match.faces, prototype_vertices(body, dictionary, mesh=match), config)
        # The whole-dictionary pass ranks its representatives among themselves only, so a
        # coarser mesh does (decimated from the matching mesh, same skin weights).
        rep = _decimated(match, config.global_pass.rep_faces)
        rep_mesh = (
            mesh if rep is match else MatchingMesh.of(rep.faces, prototype_vertices(body, dictionary, mesh=rep), config)
        )
        horizon = round(config.search.successor_s / dictionary.frame_time)
        successors = successor_table(
            dictionary.sequence_labels,
            dictionary.sequence_file,
            horizon,
            config.search.max_successors,
            dictionary.num_prototypes,
        )
        idx = body.skeleton.indices(dictionary.posture_joints)
        heading = root_heading(matrix_from_quat_wxyz(dictionary.rotations[:, 0]))
        # Whole-dictionary search: clusters of root-relative joints turned to face +Z.
        joints = dictionary.joints_body[:, idx] - dictionary.joints_body[:, :1]
        facing = turn_about_vertical(joints, -heading)
        gp = config.global_pass
        reps, labels = coarse_clusters(
            facing.reshape(len(facing), -1), min(gp.clusters, max(1, dictionary.num_prototypes // gp.cluster_min))
        )
        return SearchIndex._derived(
            index_fingerprint(body, dictionary, config),
            body,
            dictionary,
            match,
            mesh,
            rep_mesh,
            heading,
            successors,
            reps,
            labels,
            refine,
            config.beyond.arm_spread,
        )

    @staticmethod
    def _derived(
        fingerprint: str,
        body: Body,
        dictionary: PostureDictionary,
        match: SkinnedMesh,
        mesh: MatchingMesh,
        rep_mesh: MatchingMesh,
        heading: np.ndarray,
        successors: list[np.ndarray],
        reps: np.ndarray,
        labels: np.ndarray,
        refine: np.ndarray,
        arm_spread_count: int,
    ) -> SearchIndex:
        """The index from its stored parts, plus what is cheap to derive from them."""
        verts = mesh.proto_vertices
        chains = limb_chains(body.skeleton)
        # Only the dictionary's arms search needs the arms' shapes (a forward kinematics of
        # every prototype per arm).
        shapes = [limb_shapes(body.skeleton, dictionary.rotations, c) for c in chains] if arm_spread_count > 0 else []
        horizontal = np.linalg.norm(verts[..., [0, 2]], axis=-1)
        idx = body.skeleton.indices(dictionary.posture_joints)
        seq_R = matrix_from_quat_wxyz(dictionary.sequence_rotations)
        return SearchIndex(
            fingerprint=fingerprint,
            match_mesh=match,
            mesh=mesh,
            rep_mesh=rep_mesh,
            proto_radius=horizontal.max(axis=1).astype(np.float64),
            proto_y_range=np.stack([verts[..., 1].min(axis=1), verts[..., 1].max(axis=1)], axis=1).astype(np.float64),
            proto_heading=heading,
            posture_joints=idx,
            sequence_vectors=posture_vectors(seq_R, idx),
            successors=successors,
            cluster_reps=reps,
            cluster_labels=labels,
            arm_chains=chains,
            arm_shapes=shapes,
            arm_spread=[spread_limbs(sh, arm_spread_count) for sh in shapes],
            arm_faces=[LimbFaces.of(match.faces, np.any(match.weights[:, c] != 0, axis=1)) for c in chains],
            refine_joints=refine,
            initial_prototype=int(dictionary.sequence_labels[0]),
        )

    @property
    def num_prototypes(self) -> int:
        return int(self.mesh.proto_vertices.shape[0])

    def save(self, path: str | Path) -> None:
        """Write the index (.npz); `load` it with the same body, dictionary and settings."""
        sizes = np.array([s.size for s in self.successors], np.int64)
        arrays = {
            "match_vertices": self.match_mesh.vertices,
            "match_faces": self.match_mesh.faces,
            "match_weights": self.match_mesh.weights,
            "proto_vertices": self.mesh.proto_vertices,
            "heading": self.proto_heading,
            "successor_sizes": sizes,
            "successors": np.concatenate(self.successors) if self.successors else np.zeros(0, np.int64),
            "cluster_reps": self.cluster_reps,
            "cluster_labels": self.cluster_labels,
        }
        if self.rep_mesh is not self.mesh:
            arrays["rep_proto_vertices"] = self.rep_mesh.proto_vertices
            arrays["rep_faces"] = self.rep_mesh.faces
        save_npz(path, INDEX_FORMAT, INDEX_FORMAT_VERSION, {"fingerprint": self.fingerprint}, arrays)

    @staticmethod
    def load(path: str | Path, body: Body, dictionary: PostureDictionary, config: EstimatorConfig) -> SearchIndex:
        """Read an index written by `save`. ValueError when it was built from another body,
        dictionary or settings (build it again then)."""
        meta, a = load_npz(path, INDEX_FORMAT, INDEX_FORMAT_VERSION, "vfs dictionary index")
        expected = index_fingerprint(body, dictionary, config)
        if meta.get("fingerprint") != expected:
            raise ValueError(f"{path}: the search index was built from another body, dictionary or settings")
        _check_rig(body, dictionary)
        match = SkinnedMesh(a["match_vertices"], a["match_faces"], a["match_weights"])
        mesh = MatchingMesh.of(match.faces, a["proto_vertices"], config)
        rep_mesh = (
            mesh if "rep_proto_vertices" not in a else MatchingMesh.of(a["rep_faces"], a["rep_proto_vertices"], config)
        )
        successors = (
            np.split(a["successors"], np.cumsum(a["successor_sizes"])[:-1]) if a["successor_sizes"].size else []
        )
        return SearchIndex._derived(
            expected,
            body,
            dictionary,
            match,
            mesh,
            rep_mesh,
            a["heading"],
            [s.astype(np.int64) for s in successors],
            a["cluster_reps"],
            a["cluster_labels"],
            _checked_refine_joints(body, config),
            config.beyond.arm_spread,
        )


def _check_rig(body: Body, dictionary: PostureDictionary) -> None:
    if tuple(dictionary.joint_names) != tuple(body.skeleton.names):
        raise ValueError("the dictionary was built for another rig than the body's; rebuild it with this body")
