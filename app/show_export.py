"""A show's motion as files other tools open (`GET /api/shows/{id}/motion.glb|.bvh|.jsonl`,
`vfs export`): glTF 2.0 (the subject's skinned body with its skeleton as glTF joints, and
the smoothed motion as one animation per take: rotation samplers for every joint, a
translation sampler for the root; optionally the raw estimate as more animations), BVH
(the smoothed motion of one take) and the stored JSON Lines.

glTF's frame is ours (right-handed, metres, +Y up, the asset facing +Z), so nothing is
converted. The rig's rest orientations are the identity, so each joint node rests at its
offset from its parent with no rotation, and its inverse bind matrix is a translation by
minus its rest position. Built with pygltflib: the arrays go into the one binary buffer a
GLB holds, each behind its buffer view and accessor.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from estimator.body import Body

#: Skin influences per vertex (glTF's JOINTS_0 / WEIGHTS_0 hold four).
INFLUENCES = 4


@dataclass
class _Packer:
    """The GLB's binary buffer, grown one accessor at a time."""

    blob: bytearray = field(default_factory=bytearray)
    views: list[Any] = field(default_factory=list)
    accessors: list[Any] = field(default_factory=list)

    def add(self, data: np.ndarray, kind: str, target: int | None = None, bounds: bool = False) -> int:
        """Append `data` (rows of one element each) as an accessor of glTF type `kind`."""
        from pygltflib import Accessor, BufferView

        component = {np.dtype(np.float32): 5126, np.dtype(np.uint8): 5121, np.dtype(np.uint32): 5125}
        a = np.ascontiguousarray(data)
        while len(self.blob) % 4:
            self.blob.append(0)
        self.views.append(BufferView(buffer=0, byteOffset=len(self.blob), byteLength=a.nbytes, target=target))
        self.blob.extend(a.tobytes())
        rows = a.reshape(len(a), -1)
        self.accessors.append(
            Accessor(
                bufferView=len(self.views) - 1,
                componentType=component[a.dtype],
                count=len(a),
                type=kind,
                min=rows.min(axis=0).tolist() if bounds else None,
                max=rows.max(axis=0).tolist() if bounds else None,
            )
        )
        return len(self.accessors) - 1


@dataclass(frozen=True)
class Take:
    """One take's frames for an animation: times (F,) seconds from its first frame, root
    positions (F, 3) metres, world, local rotations (F, J, 4) wxyz."""

    name: str
    times: np.ndarray
    root: np.ndarray
    rotations: np.ndarray


def takes_from_records(
    records: Iterable[dict[str, Any]], joint_names: tuple[str, ...], key: str = "smoothed"
) -> list[Take]:
    """The takes of a show's stored records (docs/formats.md): per take, the frames that
    carry a pose under `key` ("smoothed", or "raw" for the estimate itself)."""
    by_take: dict[int, list[tuple[float, list[float], list[list[float]]]]] = {}
    for r in records:
        if key == "smoothed":
            root, rot = r["smoothed"]["position"], r["smoothed"]["rotations"]
        else:
            root, rot = r["position"] if r.get("joints") else None, r["rotations"]
        if root is None or not rot:
            continue
        by_take.setdefault(int(r.get("take", 0)), []).append((float(r["t"]), root, [rot[n] for n in joint_names]))
    takes = []
    for take, rows in sorted(by_take.items()):
        times = np.array([t for t, _, _ in rows])
        order = np.argsort(times, kind="stable")
        keep = order[np.concatenate([[True], np.diff(times[order]) > 0])]  # strictly increasing key times
        takes.append(
            Take(
                f"{key} take {take}",
                times[keep] - times[keep[0]],
                np.array([rows[i][1] for i in keep]),
                np.array([rows[i][2] for i in keep]),
            )
        )
    return takes


def show_glb(body: Body, takes: list[Take], name: str = "vfs show") -> bytes:
    """The GLB file (bytes) of the body skinned to its rig and one animation per take."""
    from pygltflib import (
        GLTF2,
        Animation,
        AnimationChannel,
        AnimationChannelTarget,
        AnimationSampler,
        Asset,
        Attributes,
        Buffer,
        Material,
        Mesh,
        Node,
        PbrMetallicRoughness,
        Primitive,
        Scene,
        Skin,
    )

    sk = body.skeleton
    mesh = body.full
    J = sk.num_joints
    pack = _Packer()
    # The mesh in its bind pose (the rest posture), with its four strongest joints a vertex.
    top = np.argsort(-mesh.weights, axis=1)[:, :INFLUENCES]
    weights = np.take_along_axis(mesh.weights, top, axis=1)
    weights = (weights / weights.sum(axis=1, keepdims=True)).astype(np.float32)
    top[weights == 0] = 0  # an unused influence names joint 0, as the validator expects
    import trimesh

    normals = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).vertex_normals
    normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    attributes = Attributes(
        POSITION=pack.add(mesh.vertices.astype(np.float32), "VEC3", 34962, bounds=True),
        NORMAL=pack.add(normals.astype(np.float32), "VEC3", 34962),
        JOINTS_0=pack.add(top.astype(np.uint8), "VEC4", 34962),
        WEIGHTS_0=pack.add(weights, "VEC4", 34962),
    )
    indices = pack.add(mesh.faces.astype(np.uint32).reshape(-1), "SCALAR", 34963)
    rest = sk.rest_positions()
    bind = np.tile(np.eye(4, dtype=np.float32), (J, 1, 1))
    bind[:, :3, 3] = -rest
    inverse_bind = pack.add(bind.transpose(0, 2, 1).reshape(J, 16), "MAT4")  # column-major
    joints = [
        Node(
            name=n,
            translation=[float(v) for v in sk.rest_offsets[j]],
            children=[c for c in range(J) if sk.parents[c] == j],
        )
        for j, n in enumerate(sk.names)
    ]
    body_node = Node(name="body", mesh=0, skin=0)
    animations = []
    for take in takes:
        samplers, channels = [], []
        times = pack.add(take.times.astype(np.float32), "SCALAR", bounds=True)
        samplers.append(AnimationSampler(input=times, output=pack.add(take.root.astype(np.float32), "VEC3")))
        channels.append(AnimationChannel(sampler=0, target=AnimationChannelTarget(node=0, path="translation")))
        xyzw = take.rotations[..., [1, 2, 3, 0]].astype(np.float32)
        for j in range(J):
            samplers.append(AnimationSampler(input=times, output=pack.add(xyzw[:, j], "VEC4")))
            channels.append(
                AnimationChannel(sampler=len(samplers) - 1, target=AnimationChannelTarget(node=j, path="rotation"))
            )
        animations.append(Animation(name=take.name, samplers=samplers, channels=channels))
    gltf = GLTF2(
        asset=Asset(version="2.0", generator="virtual-fashion-show"),
        scene=0,
        scenes=[Scene(name=name, nodes=[0, J])],
        nodes=[*joints, body_node],
        meshes=[Mesh(name="body", primitives=[Primitive(attributes=attributes, indices=indices, material=0)])],
        # Not metallic (glTF's default would be, and a metal without an environment renders black).
        materials=[
            Material(
                name="body",
                pbrMetallicRoughness=PbrMetallicRoughness(
                    baseColorFactor=[0.8, 0.62, 0.52, 1.0], metallicFactor=0.0, roughnessFactor=0.8
                ),
            )
        ],
        skins=[Skin(name="cmu_mb", joints=list(range(J)), inverseBindMatrices=inverse_bind, skeleton=0)],
        animations=animations,
        accessors=pack.accessors,
        bufferViews=pack.views,
        buffers=[Buffer(byteLength=len(pack.blob))],
    )
    gltf.set_binary_blob(bytes(pack.blob))
    return b"".join(gltf.save_to_bytes())


def write_records_bvh(
    body: Body,
    records: list[dict[str, Any]],
    path: Path,
    take: int | None = None,
    fps: float | None = None,
    unit_m: float = 1.0,
) -> None:
    """Write to `path` the smoothed motion of one take (default: the first with two smoothed frames or more,
    as a show's first loop may hold a single one under load) as BVH text: the body's rig,
    the estimated root position, lengths in units of `unit_m` metres (0.01: centimetres).
    With `fps` resampled to that fixed rate from the take's first frame (estimator/resample.py),
    else at the take's median frame gap. ValueError when the take has fewer than two smoothed
    frames."""
    from estimator.bvh import motion_from_rotations, write_bvh
    from estimator.resample import fixed_rate_times, resample_motion
    from estimator.skeleton import matrix_from_quat_wxyz

    takes = {t.name: t for t in takes_from_records(records, body.skeleton.names)}
    moving = (name for name, t in takes.items() if len(t.times) >= 2)
    wanted = f"smoothed take {take}" if take is not None else next(moving, None)
    if wanted not in takes or len(takes[str(wanted)].times) < 2:
        known = sorted(int(n.rsplit(" ", 1)[1]) for n in takes)
        which = "no take" if take is None else f"take {take} is not one"
        raise ValueError(f"{which} with two smoothed frames or more (takes with motion: {known})")
    t = takes[str(wanted)]
    root, rotations = t.root, t.rotations
    if fps is None:
        frame_time = float(np.median(np.diff(t.times)))
    else:
        frame_time = 1.0 / fps
        root, rotations = resample_motion(t.times, root, rotations, fixed_rate_times(0.0, float(t.times[-1]), fps))
    motion = motion_from_rotations(body.skeleton, matrix_from_quat_wxyz(rotations), root, frame_time)
    write_bvh(motion, path, unit_m=unit_m)
