from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estimator.body import Body, Phenotype, skin


def _rest(body, batch: int = 1) -> tuple[np.ndarray, np.ndarray]:
    J = body.skeleton.num_joints
    R = np.broadcast_to(np.eye(3), (batch, J, 3, 3)).copy()
    root = np.tile(body.skeleton.rest_offsets[0], (batch, 1))
    return R, root


def test_body_layout(body) -> None:
    assert body.skeleton.names[:3] == ("Hips", "LHipJoint", "LeftUpLeg")
    assert body.skeleton.num_joints == 31
    assert 1900 <= body.match.num_faces <= 2100
    assert body.full.num_faces > 20000
    v = body.full.vertices
    assert v[:, 1].min() == pytest.approx(0.0, abs=1e-9)  # feet on the floor
    assert 1.4 < v[:, 1].max() < 2.0  # a human's height, metres
    assert body.hb == pytest.approx(body.skeleton.rest_positions()[0, 1])
    left_hand = body.skeleton.rest_positions()[body.skeleton.index("LeftHand")]
    assert left_hand[0] > 0.2  # the body's left is +X


@pytest.mark.parametrize("mesh_name", ["full", "match"])
def test_rest_posture_reproduces_rest_mesh(body, mesh_name: str) -> None:
    mesh = getattr(body, mesh_name)
    R, root = _rest(body)
    np.testing.assert_allclose(skin(mesh, body.skeleton, R, root)[0], mesh.vertices, atol=1e-9)


@pytest.mark.parametrize("joint", ["LeftForeArm", "RightLeg", "Head", "LeftHand"])
def test_rotating_one_joint_moves_only_what_it_weights(body, joint: str) -> None:
    skel = body.skeleton
    j = skel.index(joint)
    R, root = _rest(body)
    R[0, j] = Rotation.from_euler("x", 40, degrees=True).as_matrix()
    moved = np.linalg.norm(skin(body.full, skel, R, root)[0] - body.full.vertices, axis=1) > 1e-9
    influenced = body.full.weights[:, [j, *skel.descendants(j)]].sum(axis=1) > 0
    assert moved.any()
    assert not (moved & ~influenced).any()
    # And every vertex the joint or its children weight does move (rotation about a joint
    # centre moves every point off its axis).
    assert (moved | ~influenced).mean() > 0.999


def test_batch_skinning_equals_one_by_one(body) -> None:
    rng = np.random.default_rng(1)
    R, root = _rest(body, 3)
    R[:, 1:] = Rotation.from_rotvec(rng.normal(0, 0.3, (3 * 30, 3))).as_matrix().reshape(3, 30, 3, 3)
    root += rng.normal(0, 1, (3, 3))
    batch = skin(body.match, body.skeleton, R, root)
    for i in range(3):
        np.testing.assert_allclose(batch[i], skin(body.match, body.skeleton, R[i : i + 1], root[i : i + 1])[0])


@pytest.mark.parametrize("mesh_name", ["full", "match"])
def test_skinning_equals_the_sum_over_every_joint(body, mesh_name: str) -> None:
    """The kernel sums each vertex's non-zero weights only: the same vertices as the
    weighted sum over all joints of the joints' affine maps."""
    from estimator.body import skinning_transforms

    mesh = getattr(body, mesh_name)
    rng = np.random.default_rng(4)
    R, root = _rest(body, 2)
    R[:, 1:] = Rotation.from_rotvec(rng.normal(0, 0.4, (2 * 30, 3))).as_matrix().reshape(2, 30, 3, 3)
    A, b = skinning_transforms(body.skeleton, R, root)
    every_joint = np.einsum("vj,kjab,vb->kva", mesh.weights, A, mesh.vertices) + np.einsum(
        "vj,kja->kva", mesh.weights, b
    )
    assert ((mesh.weights > 0).sum(axis=1) > 1).any()  # vertices that blend several joints
    np.testing.assert_allclose(skin(mesh, body.skeleton, R, root), every_joint, rtol=0, atol=1e-9)


def test_save_load_round_trip(body, tmp_path: Path) -> None:
    p = tmp_path / "b.npz"
    body.save(p)
    b2 = Body.load(p)
    assert b2.skeleton.names == body.skeleton.names
    np.testing.assert_array_equal(b2.match.faces, body.match.faces)
    np.testing.assert_allclose(b2.full.vertices, body.full.vertices)
    assert b2.hb == body.hb


def test_bad_body_file(tmp_path: Path) -> None:
    p = tmp_path / "x.npz"
    p.write_text("not a body")
    with pytest.raises(ValueError, match="not a vfs-body file"):
        Body.load(p)
    with pytest.raises(FileNotFoundError, match="vfs body build"):
        Body.load(tmp_path / "missing.npz")


def test_phenotype_range() -> None:
    with pytest.raises(ValueError, match="height"):
        Phenotype(height=1.5)
