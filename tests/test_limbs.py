"""Postures beyond the dictionary's (estimator/posture/limbs.py, blend.py, beyond.py): the
arm chains, the recombined, turned and blended rotations, the scorer's vertex rows, and the
steps that pick an arm (`beyond.arm_donors`, `beyond.arm_bases`), a turn
(`beyond.refine_steps_deg`) or a blend (`beyond.blend_candidates`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estimator.body import skin
from estimator.config import EstimatorConfig
from estimator.dictionary import build_dictionary
from estimator.heading import turn_root
from estimator.pipeline import Pipeline
from estimator.posture.beyond import (
    beyond_dictionary,
    blend,
    carried_arms,
    dictionary_arms,
    recombine_arms,
    recombine_bases,
    refine_turns,
)
from estimator.posture.blend import blended_postures
from estimator.posture.fit import PostureFitter, local_search
from estimator.posture.limbs import (
    best_turns,
    limb_chains,
    limb_shapes,
    nearest_limbs,
    spread_limbs,
    turned_joints,
    with_limb,
)
from estimator.posture.render.raster import RasterRenderer
from estimator.posture.scoring import FrameScorer, FrameSearch, PostureFit
from estimator.posture.search import SearchResult
from estimator.skeleton import DEFAULT_POSTURE_JOINTS, matrix_from_quat_wxyz
from estimator.synth.choreography import default_runway, generate
from estimator.synth.stage import StageSpec, build_rig


def test_arm_chains_are_the_shoulders_and_everything_below(body) -> None:
    sk = body.skeleton
    left, right = limb_chains(sk)
    names = [sk.names[j] for j in left]
    assert names[0] == "LeftShoulder" and {"LeftArm", "LeftForeArm", "LeftHand"} <= set(names)
    assert sk.names[right[0]] == "RightShoulder" and sk.index("RightHand") in right
    assert not set(left) & set(right)
    torso_and_legs = {sk.index(n) for n in ("Hips", "Spine1", "Neck", "Head", "LeftUpLeg", "RightUpLeg")}
    assert not torso_and_legs & (set(left.tolist()) | set(right.tolist()))


def test_with_limb_takes_only_the_chain_from_each_donor() -> None:
    rng = np.random.default_rng(0)
    base, donors = rng.normal(size=(6, 4)), rng.normal(size=(3, 6, 4))
    chain = np.array([2, 4])
    out = with_limb(base, donors, chain)
    assert out.shape == (3, 6, 4)
    np.testing.assert_array_equal(out[:, chain], donors[:, chain])
    np.testing.assert_array_equal(out[:, [0, 1, 3, 5]], np.broadcast_to(base[[0, 1, 3, 5]], (3, 4, 4)))
    with pytest.raises(ValueError, match="donors"):
        with_limb(base, donors[:, :5], chain)


@pytest.fixture(scope="module")
def staged(body):
    """A pipeline on the default rig's first area with a dictionary of the default runway."""
    motion = generate(default_runway(), body.skeleton, body.hb, 30.0)
    d = build_dictionary(body.skeleton, [motion], DEFAULT_POSTURE_JOINTS, math.radians(7))
    rig = build_rig(StageSpec(pairs=(0,)))
    config = EstimatorConfig.model_validate({"beyond": {"arm_donors": 8}})
    bgs = {c.name: np.zeros((c.size_wh[1], c.size_wh[0]), np.uint8) for c in rig.cameras}
    return Pipeline(body, d, rig, config, bgs), rig, bgs


def _two_different_left_arms(pipe: Pipeline) -> tuple[int, int]:
    """Two prototypes whose left arms' local rotations differ the most."""
    q = pipe.dictionary.rotations[:, pipe.index.arm_chains[0]]  # (P, n, 4)
    apart = (1.0 - np.abs(np.einsum("anq,bnq->abn", q, q))).sum(axis=-1)
    a, b = np.unravel_index(np.argmax(apart), apart.shape)
    return int(a), int(b)


def _observed(pipe: Pipeline, rig, rotations: np.ndarray, root: np.ndarray) -> dict[str, np.ndarray]:
    """Full-resolution masks of the matching mesh in `rotations` (J, 4) with its root at `root`."""
    mesh = pipe.index.match_mesh
    verts = skin(mesh, pipe.body.skeleton, matrix_from_quat_wxyz(rotations)[None], root[None])
    raster = RasterRenderer(mesh.faces)
    return {c.name: raster.render(verts, c, 1.0, (0, 0, *c.size_wh))[0] for c in rig.cameras}


def _scorer(pipe: Pipeline, g: np.ndarray, area, masks: dict[str, np.ndarray]) -> FrameScorer:
    """The pipeline's scorer of one frame at G with the given full-resolution masks."""
    return pipe.frame_scorer(g, area, masks)


def test_recombination_takes_the_observed_arm_and_keeps_a_right_one(staged) -> None:
    pipe, rig, _ = staged
    a, b = _two_different_left_arms(pipe)
    area = rig.areas[0]
    g = np.array([float(np.mean(area.x_range)), pipe.body.hb, float(np.mean(area.z_range))])
    root = np.array([g[0], pipe.dictionary.root_height[a], g[2]])
    left, _ = pipe.index.arm_chains
    hybrid = with_limb(pipe.dictionary.rotations[a], pipe.dictionary.rotations[[b]], left)[0]
    others = np.array([p for p in range(pipe.dictionary.num_prototypes) if p not in (a, b)][:5])
    donors = np.concatenate([others[:2], [b], others[2:]])
    start = PostureFit(prototype=a, yaw=0.0, score=0.0, camera_scores={}, shifts_px={})

    fit = recombine_arms(_scorer(pipe, g, area, _observed(pipe, rig, hybrid, root)), start, donors)
    assert fit.prototype == a and fit.rotations is not None
    np.testing.assert_array_equal(fit.rotations, hybrid)
    assert set(fit.camera_scores) == set(area.cameras) and min(fit.camera_scores.values()) > 0.9

    kept = recombine_arms(
        _scorer(pipe, g, area, _observed(pipe, rig, pipe.dictionary.rotations[a], root)), start, donors
    )
    assert kept.rotations is None


def test_scoring_vertex_rows_equals_scoring_their_prototypes(staged) -> None:
    """The scorer drawing given body-frame vertices (fused: `FusedScorer.posed_as`; and
    the unfused renderer) gives the prototypes' own scores when the vertices are theirs."""
    pipe, rig, bgs = staged
    area = rig.areas[0]
    g = np.array([float(np.mean(area.x_range)), pipe.body.hb, float(np.mean(area.z_range))])
    a, _ = _two_different_left_arms(pipe)
    masks = _observed(pipe, rig, pipe.dictionary.rotations[a], np.array([g[0], pipe.dictionary.root_height[a], g[2]]))
    protos = np.arange(0, pipe.dictionary.num_prototypes, max(1, pipe.dictionary.num_prototypes // 12))
    yaws = np.linspace(-0.3, 0.3, protos.size)
    scorer = _scorer(pipe, g, area, masks)
    verts = pipe.index.mesh.proto_vertices
    by_index, _ = scorer.score_set(protos, yaws)
    by_rows, _ = scorer.score_set(protos, yaws, vertices=verts[protos])
    positions = np.arange(protos.size)
    np.testing.assert_allclose(by_rows(positions), by_index(positions), atol=1e-12)
    unfused = EstimatorConfig.model_validate({"search": {"fused": False}})
    pipe_u = Pipeline(pipe.body, pipe.dictionary, rig, unfused, bgs)
    rows_u, _ = _scorer(pipe_u, g, area, masks).score_set(
        protos, yaws, vertices=pipe_u.index.mesh.proto_vertices[protos]
    )
    np.testing.assert_allclose(rows_u(positions), by_index(positions), atol=1e-9)
    with pytest.raises(ValueError, match="vertices must be"):
        pipe.index.mesh.fused.posed_as(verts[protos, :10])  # type: ignore[union-attr]


def test_an_arms_variants_score_the_same_drawn_by_the_arm(staged) -> None:
    """`score_postures(..., arm=)` (the rest of the body drawn once) gives the scores and
    shifts of drawing each posture whole, and refuses rows that differ beyond that arm (and
    a limb's split without the postures' own vertices)."""
    pipe, rig, _ = staged
    a, b = _two_different_left_arms(pipe)
    area = rig.areas[0]
    g = np.array([float(np.mean(area.x_range)), pipe.body.hb, float(np.mean(area.z_range))])
    root = np.array([g[0], pipe.dictionary.root_height[a], g[2]])
    rotations = pipe.dictionary.rotations
    scorer = _scorer(
        pipe, g, area, _observed(pipe, rig, with_limb(rotations[a], rotations[[b]], pipe.index.arm_chains[0])[0], root)
    )
    n = min(9, pipe.dictionary.num_prototypes)
    protos, yaws = np.full(n, a), np.full(n, 0.2)
    for arm, chain in enumerate(pipe.index.arm_chains):
        rows = with_limb(rotations[a], rotations[:n], chain)
        whole, per_whole = scorer.score_postures(rows, protos, yaws)
        by_arm, per_arm = scorer.score_postures(rows, protos, yaws, arm=arm)
        np.testing.assert_array_equal(by_arm, whole)
        for i in range(n):
            for cam, (v, d) in per_whole[i].items():
                assert per_arm[i][cam][0] == v and np.array_equal(per_arm[i][cam][1], d)
    with pytest.raises(ValueError, match="a limb's faces split"):
        scorer.score_set(protos, yaws, limb=pipe.index.arm_faces[0])  # prototypes: no vertices given
    with pytest.raises(ValueError, match="differ beyond arm 0"):
        scorer.score_postures(with_limb(rotations[a], rotations[:n], pipe.index.arm_chains[1]), protos, yaws, arm=0)


def test_turned_joints_turn_one_joint_about_each_local_axis_both_ways() -> None:
    rng = np.random.default_rng(1)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    joints = np.array([1, 3])
    out = turned_joints(q, joints, math.radians(10))
    assert out.shape == (12, 5, 4)
    for i, j in enumerate(joints):
        for k, (axis, sign) in enumerate([(0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)]):
            row = out[6 * i + k]
            np.testing.assert_array_equal(np.delete(row, j, axis=0), np.delete(q, j, axis=0))
            # the turn is local: R_new = R_old @ R_axis(+-10 deg)
            rel = matrix_from_quat_wxyz(q[j]).T @ matrix_from_quat_wxyz(row[j])
            expect = np.zeros(3)
            expect[axis] = sign * math.radians(10)
            np.testing.assert_allclose(Rotation.from_matrix(rel).as_rotvec(), expect, atol=1e-12)


def test_best_turns_applies_each_joints_gaining_turn_only() -> None:
    q = np.tile([1.0, 0.0, 0.0, 0.0], (4, 1))
    joints = np.array([0, 2])
    turned = turned_joints(q, joints, 0.2)
    gains = np.full(12, -1.0)
    gains[3] = 0.5  # joint 0, -y
    out = best_turns(q, turned, gains, joints)
    np.testing.assert_array_equal(out[0], turned[3, 0])
    np.testing.assert_array_equal(out[1:], q[1:])  # joint 2 gained nowhere: kept


def test_refinement_finds_a_turned_forearm(staged) -> None:
    """The observed posture is a prototype with its left forearm turned by 16 degrees about
    its local x axis: the refinement with one 16-degree step finds exactly that turn."""
    pipe, rig, bgs = staged
    config = EstimatorConfig.model_validate({"beyond": {"refine_steps_deg": [16.0], "refine_joints": ["LeftForeArm"]}})
    pipe = Pipeline(pipe.body, pipe.dictionary, rig, config, bgs)
    area = rig.areas[0]
    g = np.array([float(np.mean(area.x_range)), pipe.body.hb, float(np.mean(area.z_range))])
    a = int(
        np.argmax(np.linalg.norm(pipe.dictionary.joints_body[:, pipe.body.skeleton.index("LeftHand"), [0, 2]], axis=1))
    )
    truth = turned_joints(pipe.dictionary.rotations[a], pipe.index.refine_joints, math.radians(16))[0]
    root = np.array([g[0], pipe.dictionary.root_height[a], g[2]])
    start = PostureFit(prototype=a, yaw=0.0, score=0.0, camera_scores={}, shifts_px={})
    fit = refine_turns(_scorer(pipe, g, area, _observed(pipe, rig, truth, root)), start, (16.0,))
    assert fit.rotations is not None
    np.testing.assert_array_equal(fit.rotations, truth)
    kept = refine_turns(
        _scorer(pipe, g, area, _observed(pipe, rig, pipe.dictionary.rotations[a], root)), start, (16.0,)
    )
    assert kept.rotations is None


def test_refinement_joints_must_be_the_rigs(staged) -> None:
    pipe, rig, bgs = staged
    config = EstimatorConfig.model_validate({"beyond": {"refine_joints": ["LeftElbow"]}})
    with pytest.raises(ValueError, match="LeftElbow"):
        Pipeline(pipe.body, pipe.dictionary, rig, config, bgs)
    with pytest.raises(ValueError, match="90"):
        EstimatorConfig.model_validate({"beyond": {"refine_steps_deg": [120.0]}})


def test_recombining_a_runner_up_can_beat_the_winner(staged) -> None:
    """With `arm_bases` 2 the runner-up of the local search is recombined too: observed is
    the runner-up's torso with a third candidate's left arm, so the recombined runner-up
    beats the recombined winner; with 1 the winner's torso stays."""

    pipe, rig, _ = staged
    b, c = _two_different_left_arms(pipe)
    joints = pipe.dictionary.joints_body
    a = int(np.argmax(np.linalg.norm(joints - joints[b], axis=-1).max(axis=1)))  # far from b's posture
    area = rig.areas[0]
    g = np.array([float(np.mean(area.x_range)), pipe.body.hb, float(np.mean(area.z_range))])
    observed = with_limb(pipe.dictionary.rotations[b], pipe.dictionary.rotations[[c]], pipe.index.arm_chains[0])[0]
    masks = _observed(pipe, rig, observed, np.array([g[0], pipe.dictionary.root_height[b], g[2]]))
    cands = np.array([a, b, c])
    fsr = FrameSearch(cands, np.zeros(3), np.zeros((3, 3)), lambda idx: np.zeros(len(idx)), {}, 0.5)
    result = SearchResult(best=0, scores={0: 3.0, 1: 2.9, 2: 2.8})
    winner = PostureFit(prototype=a, yaw=0.0, score=3.0, camera_scores={}, shifts_px={})
    fits = {}
    for bases in (1, 2):
        fits[bases] = recombine_bases(_scorer(pipe, g, area, masks), winner, (fsr, result), 2, bases)
    assert fits[1].prototype == a
    assert fits[2].prototype == b and fits[2].rotations is not None
    np.testing.assert_array_equal(fits[2].rotations, observed)


def test_blends_turn_each_joint_part_of_the_way_on_the_shorter_arc() -> None:
    rng = np.random.default_rng(2)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1])
    turn = np.array([0.3, -0.5, 0.8])
    turn *= math.radians(60) / np.linalg.norm(turn)
    other = q.copy()
    other[2] = Rotation.from_matrix(matrix_from_quat_wxyz(q[2]) @ Rotation.from_rotvec(turn).as_matrix()).as_quat(
        scalar_first=True
    )
    flipped = other.copy()
    flipped[2] *= -1  # the same rotation, the other sign
    out = blended_postures(q, np.stack([other, flipped]), np.array([0.25, 0.5]))
    assert out.shape == (4, 5, 4) and (out[..., 0] >= 0).all()
    for row, t in zip(out, [0.25, 0.5, 0.25, 0.5], strict=True):
        np.testing.assert_allclose(np.delete(row, 2, axis=0), np.delete(q, 2, axis=0), atol=1e-12)
        rel = matrix_from_quat_wxyz(q[2]).T @ matrix_from_quat_wxyz(row[2])
        np.testing.assert_allclose(Rotation.from_matrix(rel).as_rotvec(), t * turn, atol=1e-12)
    with pytest.raises(ValueError, match="others"):
        blended_postures(q, other[None, :4], np.array([0.5]))


def test_blending_finds_a_posture_between_two_candidates(staged) -> None:
    """Observed is halfway between the winner (at yaw 0) and the runner-up turned by 0.2
    rad: the blend towards the runner-up at 0.5 is kept, exactly; a winner that is what
    she does stays."""
    pipe, rig, _ = staged
    a, b = 0, pipe.dictionary.num_prototypes // 2
    area = rig.areas[0]
    g = np.array([float(np.mean(area.x_range)), pipe.body.hb, float(np.mean(area.z_range))])
    root = np.array([g[0], pipe.dictionary.root_height[a], g[2]])
    rot = pipe.dictionary.rotations
    halfway = blended_postures(rot[a], turn_root(rot[b], 0.2)[None], np.array([0.5]))[0]
    fsr = FrameSearch(np.array([a, b]), np.array([0.0, 0.2]), np.zeros((2, 2)), lambda idx: np.zeros(len(idx)), {}, 0.5)
    result = SearchResult(best=0, scores={0: 3.0, 1: 2.9})
    winner = PostureFit(prototype=a, yaw=0.0, score=3.0, camera_scores={}, shifts_px={})
    fit = blend(
        _scorer(pipe, g, area, _observed(pipe, rig, halfway, root)), winner, (fsr, result), 1, (0.25, 0.5, 0.75)
    )
    assert fit.prototype == a and fit.rotations is not None
    np.testing.assert_allclose(fit.rotations, halfway, atol=1e-12)
    assert min(fit.camera_scores.values()) > 0.9
    kept = blend(
        _scorer(pipe, g, area, _observed(pipe, rig, rot[a], root)), winner, (fsr, result), 1, (0.25, 0.5, 0.75)
    )
    assert kept is winner
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        EstimatorConfig.model_validate({"beyond": {"blend_fractions": [0.5, 1.0]}})


def test_distinct_limbs_leave_out_donors_with_the_same_arm() -> None:
    """Donors whose chain is within the angle of the current limb or of a donor kept before
    are left out; the others are kept in order."""
    from estimator.posture.limbs import distinct_limbs

    current = np.tile([1.0, 0.0, 0.0, 0.0], (4, 1))
    chain = np.array([1, 2])

    def turned(deg: float, joint: int) -> np.ndarray:
        out = current.copy()
        out[joint] = Rotation.from_euler("x", deg, degrees=True).as_quat(scalar_first=True)
        return out

    donors = np.stack([turned(2, 1), turned(30, 1), turned(31, 1), turned(30, 3), turned(-30, 2)])
    kept = distinct_limbs(current, donors, chain, math.radians(5))
    # 2 deg: the current arm; 31: the 30-deg donor's; joint 3 is not of the chain.
    assert kept.tolist() == [1, 4]
    assert distinct_limbs(current, donors, chain, 0.0).tolist() == [0, 1, 2, 4]


def test_limb_shapes_see_the_limb_alone(body) -> None:
    """A limb's shape is where its joints lie relative to the limb root's parent: the rest
    posture's offsets, and the same whatever the torso does; turning the limb moves it."""
    sk = body.skeleton
    left, _ = limb_chains(sk)
    rest = np.tile([1.0, 0.0, 0.0, 0.0], (sk.num_joints, 1))
    shape = limb_shapes(sk, rest[None], left)[0].reshape(-1, 3)
    parent = sk.parents[int(left[0])]
    rest_pos = sk.rest_positions()
    np.testing.assert_allclose(shape, rest_pos[left] - rest_pos[parent], atol=1e-12)
    bent = rest.copy()
    for name in ("Hips", "Spine", "Spine1", "LeftUpLeg"):
        bent[sk.index(name)] = Rotation.from_euler("xz", [25, -15], degrees=True).as_quat(scalar_first=True)
    np.testing.assert_allclose(limb_shapes(sk, bent[None], left)[0].reshape(-1, 3), shape, atol=1e-12)
    raised = rest.copy()
    raised[sk.index("LeftArm")] = Rotation.from_euler("z", 80, degrees=True).as_quat(scalar_first=True)
    moved = limb_shapes(sk, raised[None], left)[0].reshape(-1, 3)
    assert np.linalg.norm(moved[-1] - shape[-1]) > 0.2
    with pytest.raises(ValueError, match="rotations"):
        limb_shapes(sk, rest[None, :5], left)


def test_spread_limbs_take_the_farthest_and_nearest_limbs_keep_apart() -> None:
    """Farthest-point sampling: the middle row first, then the far corners; shapes equal to
    one taken are not taken again. The nearest: by distance, leaving out the target's own
    and those within the spacing of a row taken."""
    shapes = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.1, 0.0], [0.0, 0.5], [-1.0, 0.0]])
    assert spread_limbs(shapes, 3).tolist() == [0, 1, 2]
    assert spread_limbs(shapes, 10).tolist() == [0, 1, 2, 4, 3]  # row 5 equals row 2
    assert spread_limbs(shapes, 0).size == 0
    near = nearest_limbs(shapes, np.array([1.0, 0.0]), 3, 0.05)
    assert near.tolist() == [3, 0, 4]  # row 1 is the target itself
    assert nearest_limbs(shapes, np.array([0.0, 0.0]), 3, 0.2).tolist() == [4, 1, 2]  # 3 is within 0.2 of it, 5 of 2
    with pytest.raises(ValueError, match="target"):
        nearest_limbs(shapes, np.zeros(3), 2, 0.05)


@pytest.fixture(scope="module")
def far_arm(staged):
    """Prototype a (0) with the left arm of b, the prototype whose left arm is the furthest
    from a's, on a pipeline with the dictionary's arms on: (pipeline, left chain, a, b,
    scorer of a frame that observes a with b's arm, scorer of one that observes a itself,
    that posture, a's fit)."""
    pipe, rig, bgs = staged
    config = EstimatorConfig.model_validate({"beyond": {"arm_spread": 8, "arm_near": 8}})
    wide = Pipeline(pipe.body, pipe.dictionary, rig, config, bgs)
    left, _ = wide.index.arm_chains
    shapes = wide.index.arm_shapes[0]
    a = 0
    b = int(np.argmax(np.linalg.norm(shapes - shapes[a], axis=1)))
    area = rig.areas[0]
    g = np.array([float(np.mean(area.x_range)), pipe.body.hb, float(np.mean(area.z_range))])
    root = np.array([g[0], pipe.dictionary.root_height[a], g[2]])
    rot = pipe.dictionary.rotations
    observed = with_limb(rot[a], rot[[b]], left)[0]
    start = PostureFit(prototype=a, yaw=0.0, score=0.0, camera_scores={}, shifts_px={})
    hybrid = _scorer(wide, g, area, _observed(wide, rig, observed, root))
    itself = _scorer(wide, g, area, _observed(wide, rig, rot[a], root))
    return wide, left, a, b, hybrid, itself, observed, start


def test_the_dictionarys_arms_reach_an_arm_no_local_candidate_holds(far_arm) -> None:
    """Observed: prototype a with the left arm of b. No local donor is offered; the spread
    and nearest arms of the whole dictionary bring the winner's left hand to within a few
    centimetres of b's, and a winner that is what she does stays as it is."""
    wide, left, a, b, hybrid, itself, observed, start = far_arm
    shapes, rot = wide.index.arm_shapes[0], wide.dictionary.rotations
    fit = dictionary_arms(hybrid, start, 8, 0.03)
    assert fit.prototype == a and fit.rotations is not None
    hand = limb_shapes(wide.body.skeleton, fit.rotations[None], left)[0][-3:]
    assert np.linalg.norm(hand - shapes[b][-3:]) < 0.25 * np.linalg.norm(shapes[a][-3:] - shapes[b][-3:])
    np.testing.assert_array_equal(
        fit.rotations[~np.isin(np.arange(len(observed)), left)], rot[a][~np.isin(np.arange(len(observed)), left)]
    )
    kept = dictionary_arms(itself, start, 8, 0.03)
    assert kept.rotations is None


def test_carried_arms_start_from_the_last_posture_frames_arm(far_arm) -> None:
    """Observed: prototype a with the left arm of b, as the last posture frame found it. The
    winner a takes the carried arm exactly (its rest unchanged); carried from a fit that
    holds a's own arm, the winner stays as it is."""
    _, _, a, _, hybrid, itself, observed, start = far_arm
    last = PostureFit(prototype=a, yaw=0.0, score=0.0, camera_scores={}, shifts_px={}, rotations=observed)
    fit = carried_arms(hybrid, start, last, 8, 0.03)
    assert fit.prototype == a and fit.rotations is not None
    np.testing.assert_array_equal(fit.rotations, observed)
    kept = carried_arms(itself, start, start, 8, 0.03)
    assert kept.rotations is None


def test_the_gate_spares_a_clear_winner_the_full_search_and_never_the_carried_arms(staged, far_arm) -> None:
    """`beyond.clear_score`: observed, prototype a with the left arm of b. A winner whose
    mean per-camera score reaches the gate keeps its own arm on a full-search frame; one
    below it gets the dictionary's arms; on a frame that carries the last fit's arm, the
    carried arm is taken whatever the winner scored."""
    _, rig, bgs = staged
    wide, _, a, _, _, _, observed, start = far_arm
    config = EstimatorConfig.model_validate({"beyond": {"arm_spread": 8, "arm_near": 8, "clear_score": 0.6}})
    gated = Pipeline(wide.body, wide.dictionary, rig, config, bgs)
    area = rig.areas[0]
    g = np.array([float(np.mean(area.x_range)), wide.body.hb, float(np.mean(area.z_range))])
    root = np.array([g[0], wide.dictionary.root_height[a], g[2]])
    scorer = _scorer(gated, g, area, _observed(gated, rig, observed, root))
    local = local_search(scorer, start)

    def scoring(per_camera: float) -> PostureFit:
        scores = dict.fromkeys(area.cameras, per_camera)
        return PostureFit(prototype=a, yaw=0.0, score=per_camera * len(scores), camera_scores=scores, shifts_px={})

    assert beyond_dictionary(scorer, scoring(0.7), local).rotations is None
    searched = beyond_dictionary(scorer, scoring(0.5), local)
    assert searched.rotations is not None
    last = PostureFit(prototype=a, yaw=0.0, score=0.0, camera_scores={}, shifts_px={}, rotations=observed)
    carried = beyond_dictionary(scorer, scoring(0.7), local, carried_from=last)
    assert carried.rotations is not None
    np.testing.assert_array_equal(carried.rotations, observed)


def test_stop_when_clear_ends_the_steps_once_one_leaves_the_fit_clear(staged, far_arm, monkeypatch) -> None:
    """`beyond.stop_when_clear`: on a frame the gate may spare, a fit that the blending (or
    the arm recombination) leaves clear skips the steps after it. A frame the gate does not
    spare, or the setting off, runs every step. The steps are stand-ins that note their
    call, the blend's or the recombination's returning a clear fit."""
    from estimator.posture import beyond

    _, rig, bgs = staged
    wide, _, a, _, _, _, observed, start = far_arm
    area = rig.areas[0]
    g = np.array([float(np.mean(area.x_range)), wide.body.hb, float(np.mean(area.z_range))])
    root = np.array([g[0], wide.dictionary.root_height[a], g[2]])
    masks = _observed(wide, rig, observed, root)

    def scoring(per_camera: float) -> PostureFit:
        scores = dict.fromkeys(area.cameras, per_camera)
        return PostureFit(prototype=a, yaw=0.0, score=per_camera * len(scores), camera_scores=scores, shifts_px={})

    calls: list[str] = []

    def step(name: str, clear: set[str]):
        def run(scorer, fit, *args):
            calls.append(name)
            return scoring(0.7) if name in clear else fit

        return run

    def steps_run(stop: bool, clear: set[str], gated: bool = True) -> list[str]:
        beyond_cfg = {"blend_candidates": 3, "arm_donors": 5, "arm_spread": 8, "arm_near": 8, "clear_score": 0.6}
        config = EstimatorConfig.model_validate({"beyond": beyond_cfg | {"stop_when_clear": stop}})
        scorer = _scorer(Pipeline(wide.body, wide.dictionary, rig, config, bgs), g, area, masks)
        local = local_search(scorer, start)
        for name in ("blend", "recombine_bases", "dictionary_arms"):
            monkeypatch.setattr(beyond, name, step(name, clear))
        calls.clear()
        beyond_dictionary(scorer, scoring(0.5), local, gated=gated)
        return list(calls)

    assert steps_run(True, {"blend"}) == ["blend"]
    assert steps_run(True, {"recombine_bases"}) == ["blend", "recombine_bases"]
    assert steps_run(True, set()) == ["blend", "recombine_bases", "dictionary_arms"]
    assert steps_run(True, {"blend"}, gated=False) == ["blend", "recombine_bases", "dictionary_arms"]
    assert steps_run(False, {"blend"}) == ["blend", "recombine_bases", "dictionary_arms"]


def test_the_gate_spares_posture_frames_apart_and_never_the_start_or_a_carried_chain() -> None:
    """`PostureFitter.gated`: never on the first posture frame; with `beyond.full_every_s`,
    not on consecutive posture frames (the carried chain and the full searches that put it
    right) but on posture frames further apart than `carry_within_s`; without it, on every
    posture frame after the first."""
    last = PostureFit(prototype=0, yaw=0.0, score=1.0, camera_scores={}, shifts_px={})

    def decisions(config: EstimatorConfig, frames: range) -> list[bool]:
        fitter, out = PostureFitter(config), []
        for f in frames:
            previous = None if f == frames.start else last
            out.append(fitter.gated(previous, f / 100))
            fitter.carried_from(previous, f / 100)
        return out

    carrying = EstimatorConfig.model_validate({"beyond": {"full_every_s": 0.1, "clear_score": 0.8}})
    assert decisions(carrying, range(0, 14)) == [False] * 14
    assert decisions(carrying, range(0, 40, 2)) == [False] + [True] * 19
    assert decisions(carrying, range(0, 40, 4)) == [False] + [True] * 9
    searching = EstimatorConfig.model_validate({"beyond": {"clear_score": 0.8}})
    assert decisions(searching, range(0, 14)) == [False] + [True] * 13


def test_the_full_search_beyond_the_dictionary_runs_every_full_every_s() -> None:
    """On consecutive posture frames the first and one every `beyond.full_every_s` run the
    full search, those between carry the last fit; posture frames further apart than
    `beyond.carry_within_s` always run it; 0 (the default) never carries; a reset starts
    over."""
    last = PostureFit(prototype=0, yaw=0.0, score=1.0, camera_scores={}, shifts_px={})
    fitter = PostureFitter(EstimatorConfig.model_validate({"beyond": {"full_every_s": 0.1}}))
    carried = [fitter.carried_from(None if t == 0 else last, t / 100) for t in range(14)]
    assert [c is None for c in carried] == [True] + [False] * 9 + [True] + [False] * 3
    every_4th = [fitter.carried_from(last, t / 100) for t in range(16, 40, 4)]
    assert all(c is None for c in every_4th)
    wider = PostureFitter(EstimatorConfig.model_validate({"beyond": {"full_every_s": 0.1, "carry_within_s": 1.0}}))
    carried = [wider.carried_from(None if t == 0 else last, t / 100) for t in range(0, 24, 4)]
    assert [c is None for c in carried] == [True, False, False, True, False, False]
    wider.reset()
    assert wider.carried_from(last, 0.24) is None
    never = PostureFitter(EstimatorConfig())
    assert all(never.carried_from(last, t / 100) is None for t in range(5))
