from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from estimator.body import skin
from estimator.posture.render.fill import MeshEdges, fill_bits
from estimator.posture.render.fused import pack_observed
from estimator.posture.render.raster import RasterRenderer
from estimator.synth.choreography import default_runway, generate
from estimator.synth.stage import StageSpec, build_rig
from tests.conftest import needs_gl


@needs_gl
def test_raster_matches_pyrender_on_200_postures(body) -> None:
    """Mean IoU >= 0.98 between the numba rasteriser and pyrender (OSMesa) at 640x480."""
    from estimator.posture.render.gl import PyrenderRenderer

    motion = generate(default_runway(), body.skeleton, body.hb, 30.0)
    rng = np.random.default_rng(0)
    frames = rng.choice(motion.num_frames, 200, replace=False)
    rig = build_rig(StageSpec(pairs=(0, 1)))
    # Put every posture somewhere in area 0 or 1, seen by that area's pair.
    root = np.stack([rng.uniform(0.3, 2.7, 200), motion.root_positions[frames, 1], rng.uniform(0.3, 6.3, 200)], axis=1)
    verts = skin(body.match, body.skeleton, motion.local_rotations[frames], root)
    raster, gl = RasterRenderer(body.match.faces), PyrenderRenderer(body.match.faces)
    ious = []
    for i in range(200):
        area = rig.area_at(root[i, 0], root[i, 2])
        for name in area.cameras:
            cam = rig.camera(name)
            a = raster.render(verts[i : i + 1], cam, 1.0, (0, 0, 640, 480))[0].astype(bool)
            b = gl.render(verts[i : i + 1], cam, 1.0, (0, 0, 640, 480))[0].astype(bool)
            ious.append((a & b).sum() / (a | b).sum())
    assert np.mean(ious) >= 0.98, np.mean(ious)
    assert np.min(ious) > 0.9


def test_raster_window_and_scale(body) -> None:
    """A window of a half-resolution rendering equals the same window cut from the full
    half-resolution image."""
    rig = build_rig(StageSpec(pairs=(0,)))
    cam = rig.camera("cam0")
    R = np.broadcast_to(np.eye(3), (1, body.skeleton.num_joints, 3, 3)).copy()
    verts = skin(body.match, body.skeleton, R, np.array([[1.5, body.hb, 1.5]]))
    r = RasterRenderer(body.match.faces)
    full = r.render(verts, cam, 0.5, (0, 0, 320, 240))[0]
    ys, xs = np.nonzero(full)
    assert 3000 > full.sum() > 300
    roi = (int(xs.min()) - 3, int(ys.min()) - 3, int(np.ptp(xs)) + 7, int(np.ptp(ys)) + 7)
    part = r.render(verts, cam, 0.5, roi)[0]
    np.testing.assert_array_equal(part, full[roi[1] : roi[1] + roi[3], roi[0] : roi[0] + roi[2]])


def _walk_postures(body, n: int, seed: int):  # type: ignore[no-untyped-def]
    motion = generate(default_runway(), body.skeleton, body.hb, 30.0)
    rng = np.random.default_rng(seed)
    frames = rng.choice(motion.num_frames, n, replace=False)
    return motion.local_rotations[frames], motion.root_positions[frames, 1], rng


def test_compiled_projection_equals_opencv() -> None:
    """The fused scorer's projection (SIMD loop over coordinate rows) gives OpenCV's pixels
    (`project_scaled`: projectPoints, distortion, the matching scale's pixel centres) to
    float32 precision, and NaN behind the camera."""
    from estimator.posture.render.fused import pack_camera, project_points
    from estimator.posture.render.projection import project_scaled

    cam = build_rig(StageSpec(pairs=(0,))).camera("cam0")
    cam = dataclasses.replace(cam, dist=np.array([-0.12, 0.03, 0.001, -0.002, 0.004]))
    rng = np.random.default_rng(9)
    points = np.stack([rng.uniform(0, 3, 500), rng.uniform(0, 2, 500), rng.uniform(0, 7, 500)], axis=1)
    ahead = cam.to_camera(points)[:, 2] > 0.5
    got = project_points(points, pack_camera(cam, 0.5))
    np.testing.assert_allclose(got[ahead], project_scaled(points[ahead], cam, 0.5), atol=2e-3)
    behind = cam.center_world - 0.5 * cam.R[2]  # half a metre behind the camera, on its axis
    assert np.isnan(project_points(behind[None], pack_camera(cam, 0.5))).all()


@pytest.mark.parametrize(
    ("similarity", "contour_weight", "s", "noise"),
    [
        ("paper", 0.0, 4, 0.05),
        ("iou", 0.0, 4, 0.05),
        ("iou", 0.4, 4, 0.05),
        ("paper", 0.4, 36, 0.05),
        ("iou", 0.4, 4, 0.0),
    ],
)
def test_fused_scorer_equals_render_then_match(
    body, similarity: str, contour_weight: float, s: int, noise: float
) -> None:
    """Projection, fill and popcount matching in one call give exactly the scores and
    shifts of RasterRenderer masks scored by best_shift_scores, with either measure, and
    with the contour term (bit-packed bands against the distance transforms of
    `contour_similarity_reference`; shifts past a word, too). Without noise the observed
    outline is one candidate's own, so the term's dilations end early for it (and for
    those near it) once they hold every observed outline pixel."""
    from estimator.posture.contour import observed_contour_distance
    from estimator.posture.render.fused import FusedScorer
    from estimator.posture.similarity import best_shift_scores

    rig = build_rig(StageSpec(pairs=(0,)))
    cams = [rig.camera("cam0"), rig.camera("cam1")]
    rots, heights, rng = _walk_postures(body, 24, 1)
    root = np.stack([np.full(24, 1.5), heights, np.full(24, 1.4)], axis=1)
    world = skin(body.match, body.skeleton, rots, root).astype(np.float32)
    raster = RasterRenderer(body.match.faces)
    scale = 0.5
    rois, observed = [], []
    for cam in cams:
        full = raster.render(world[:1], cam, scale, (0, 0, 320, 240))[0]
        ys, xs = np.nonzero(full)
        roi = (int(xs.min()) - 20, int(ys.min()) - 15, int(np.ptp(xs)) + 41, int(np.ptp(ys)) + 31)
        obs = raster.render(world[1:2], cam, scale, roi)[0].astype(bool)
        obs |= rng.random(obs.shape) < noise  # noise, so that rho_out matters
        rois.append(roi)
        observed.append(obs)
    tau = 5
    distances = [observed_contour_distance(o, tau) for o in observed]
    assert max(r[2] for r in rois) > 64  # outlines and bands cross word boundaries
    fused = FusedScorer(body.match.faces, world)  # world vertices as "prototypes": no turn, no offset
    views = FusedScorer.views(
        cams, scale, rois, observed, s, similarity=similarity, contour=(distances, tau, contour_weight)
    )
    scores, shifts = fused.score(views, np.arange(24), np.zeros(24), np.zeros((24, 3)))
    for c, cam in enumerate(cams):
        masks = raster.render(world, cam, scale, rois[c])
        ref, ref_shift = best_shift_scores(masks, observed[c], s, similarity, (distances[c], tau, contour_weight))
        np.testing.assert_allclose(scores[:, c], ref, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(shifts[:, c], ref_shift)
        if contour_weight == 0.0:
            np.testing.assert_array_equal(scores[:, c], ref)


def test_fused_scorer_turns_and_places_prototypes(body) -> None:
    """Yaw and offset applied inside the kernel match turning and moving the mesh first."""
    from estimator.heading import yaw_matrices
    from estimator.posture.render.fused import FusedScorer

    rig = build_rig(StageSpec(pairs=(0,)))
    cam = rig.camera("cam0")
    rots, heights, rng = _walk_postures(body, 12, 2)
    local = skin(body.match, body.skeleton, rots, np.zeros((12, 3))).astype(np.float32)
    yaws = rng.uniform(-np.pi, np.pi, 12)
    offsets = np.stack([rng.uniform(1.0, 2.0, 12), heights, rng.uniform(1.0, 2.0, 12)], axis=1)
    world = (np.einsum("nab,nvb->nva", yaw_matrices(yaws), local) + offsets[:, None]).astype(np.float32)
    raster = RasterRenderer(body.match.faces)
    roi = (40, 20, 240, 200)
    obs = raster.render(world[:1], cam, 0.5, roi)[0].astype(bool)
    views = FusedScorer.views([cam], 0.5, [roi], [obs], 4)
    turned, _ = FusedScorer(body.match.faces, local).score(views, np.arange(12), yaws, offsets)
    moved, _ = FusedScorer(body.match.faces, world).score(views, np.arange(12), np.zeros(12), np.zeros((12, 3)))
    np.testing.assert_allclose(turned, moved, atol=2e-3)  # float32 vs float64 world coordinates
    assert turned[0, 0] > 0.95  # the observed one


@pytest.mark.parametrize("contour_weight", [0.0, 0.5])
def test_arm_variants_drawn_by_the_arm_score_as_drawn_whole(body, contour_weight: float) -> None:
    """Postures that differ in one arm only, scored with the rest of the body filled once
    (`LimbFaces`), give exactly the scores and shifts of filling each whole, for either
    arm, at a yaw and an offset; postures at different yaws are refused."""
    from estimator.heading import yaw_matrices
    from estimator.posture.contour import observed_contour_distance
    from estimator.posture.limbs import limb_chains
    from estimator.posture.render.fused import FusedScorer, LimbFaces

    rig = build_rig(StageSpec(pairs=(0,)))
    cams = [rig.camera("cam0"), rig.camera("cam1")]
    rots, heights, rng = _walk_postures(body, 17, 3)
    yaw, offset = 0.7, np.array([1.5, heights[0], 1.4])
    raster = RasterRenderer(body.match.faces)
    for chain in limb_chains(body.skeleton):
        variants = np.repeat(rots[:1], 17, axis=0)
        variants[1:, chain] = rots[1:, chain]  # the first posture with each other's arm
        local = skin(body.match, body.skeleton, variants, np.zeros((17, 3))).astype(np.float32)
        world = (local[3] @ yaw_matrices(np.array([yaw]))[0].T + offset).astype(np.float32)
        rois, observed = [], []
        for cam in cams:
            full = raster.render(world[None], cam, 0.5, (0, 0, 320, 240))[0]
            ys, xs = np.nonzero(full)
            rois.append((int(xs.min()) - 12, int(ys.min()) - 12, int(np.ptp(xs)) + 25, int(np.ptp(ys)) + 25))
            obs = raster.render(world[None], cam, 0.5, rois[-1])[0].astype(bool)
            observed.append(obs | (rng.random(obs.shape) < 0.03))
        distances = [observed_contour_distance(o, 6) for o in observed]
        views = FusedScorer.views(
            cams, 0.5, rois, observed, 4, similarity="iou", contour=(distances, 6, contour_weight)
        )
        fused = FusedScorer(body.match.faces, local)
        moved = np.zeros(local.shape[1], bool)
        moved[np.flatnonzero(body.match.weights[:, chain].any(axis=1))] = True
        limb = LimbFaces.of(body.match.faces, moved)
        assert 0 < limb.moving.shape[0] < limb.still.shape[0]
        args = (views, np.arange(17), np.full(17, yaw), np.repeat(offset[None], 17, axis=0))
        whole, whole_shifts = fused.score(*args)
        split, split_shifts = fused.score(*args, limb=limb)
        np.testing.assert_array_equal(split, whole)
        np.testing.assert_array_equal(split_shifts, whole_shifts)
        assert np.argmax(whole.sum(axis=1)) == 3  # the observed posture wins
        with pytest.raises(ValueError, match="one yaw"):
            fused.score(views, np.arange(17), np.linspace(0, 1, 17), args[3], limb=limb)


@pytest.mark.parametrize("shape,s", [((37, 50), 4), ((20, 64), 3), ((9, 130), 8), ((5, 1), 0)])
def test_pack_observed_equals_shifting_the_pixels(shape: tuple[int, int], s: int) -> None:
    """Bit x of shift dx, row y + s holds observed pixel (y, x + dx - s), empty outside."""
    obs = np.random.default_rng(shape[1]).random(shape) > 0.6
    H, W = shape
    words = (W + 63) // 64 + 1
    packed, total = pack_observed(obs, s, H + 3, words)
    assert total == obs.sum()
    bits = np.unpackbits(packed.view(np.uint8), axis=-1, bitorder="little").astype(bool)
    for dx in range(2 * s + 1):
        want = np.zeros((H + 3 + 2 * s, words * 64), bool)
        for x in range(W):
            if 0 <= x + dx - s < W:
                want[s : s + H, x] = obs[:, x + dx - s]
        assert np.array_equal(bits[dx], want), dx


def _triangle_union(px: np.ndarray, faces: np.ndarray, H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """The fill rule, pixel by pixel in numpy: a pixel centre (x, y) is set when it lies on
    the inner side of (or on) the three edges of a triangle wound counter-clockwise on
    screen; triangles wound the other way, or with a vertex behind the camera (NaN), draw
    nothing. Also the pixel centres lying exactly on such a triangle's boundary (ties)."""
    want = np.zeros((H, W), bool)
    ties = np.zeros((H, W), bool)
    for a, b, c in faces:
        (ax, ay), (bx, by), (cx, cy) = (px[i].astype(np.float64) for i in (a, b, c))
        if not (bx - ax) * (cy - ay) - (by - ay) * (cx - ax) > 0:
            continue
        # Only the pixel centres within the triangle's bounding box can be inside it.
        x0, x1 = max(math.ceil(min(ax, bx, cx)), 0), min(math.floor(max(ax, bx, cx)), W - 1)
        y0, y1 = max(math.ceil(min(ay, by, cy)), 0), min(math.floor(max(ay, by, cy)), H - 1)
        if x0 > x1 or y0 > y1:
            continue
        y, x = np.mgrid[y0 : y1 + 1, x0 : x1 + 1].astype(np.float64)
        w0 = (bx - ax) * (y - ay) - (by - ay) * (x - ax)
        w1 = (cx - bx) * (y - by) - (cy - by) * (x - bx)
        w2 = (ax - cx) * (y - cy) - (ay - cy) * (x - cx)
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        want[y0 : y1 + 1, x0 : x1 + 1] |= inside
        ties[y0 : y1 + 1, x0 : x1 + 1] |= inside & ((w0 == 0) | (w1 == 0) | (w2 == 0))
    return want, ties


def _fill(px: np.ndarray, faces: np.ndarray, H: int, W: int) -> np.ndarray:
    e = MeshEdges.of(faces)
    bits = np.zeros((H, (W + 63) // 64), np.uint64)
    fill_bits(np.ascontiguousarray(px.T), faces, e.ends, e.faces, e.signs, bits, W)
    return np.unpackbits(bits.view(np.uint8), axis=1, bitorder="little")[:, :W].astype(bool)


def test_outline_fill_equals_testing_every_pixel_of_every_triangle() -> None:
    """The outline fill (estimator/posture/render/fill.py) against the per-triangle rule on a
    triangle soup: overlapping, wound both ways, non-manifold (edges with many faces),
    degenerate, one vertex behind the camera. Off the pixel grid it is the same pixel for
    pixel; with vertices on the grid, pixel centres lie exactly on edges, and only those
    ties may differ."""
    rng = np.random.default_rng(5)
    H, W = 40, 150
    px = np.concatenate([rng.uniform(-5, [W + 5, H + 5], (300, 2)), [[np.nan, np.nan]]]).astype(np.float32)
    faces = np.ascontiguousarray(np.concatenate([rng.integers(0, 300, (300, 3)), [[0, 1, 300]]]), dtype=np.int32)
    want, _ = _triangle_union(px, faces, H, W)
    assert want.sum() > 2000
    assert np.array_equal(_fill(px, faces, H, W), want)

    grid = rng.integers(0, [W, H], (60, 2)).astype(np.float32)
    grid_faces = np.ascontiguousarray(rng.integers(0, 60, (100, 3)), dtype=np.int32)
    want, ties = _triangle_union(grid, grid_faces, H, W)
    got = _fill(grid, grid_faces, H, W)
    assert want.sum() > 500 and ties.sum() > 20
    assert np.array_equal(got[~ties], want[~ties])


def test_outline_fill_equals_the_triangle_rule_on_the_body(body) -> None:
    """On 40 dictionary postures of the body at 320x240 the outline fill sets exactly the
    pixels the per-triangle rule sets (no pixel centre lies exactly on an edge there), and
    the body's edges cancel: every edge is used once each way (a closed surface)."""
    from estimator.posture.render.fused import pack_camera, project_batch

    edges = MeshEdges.of(body.match.faces)
    assert np.all(edges.signs.sum(axis=1) == 0) and np.count_nonzero(edges.signs) == 3 * body.match.num_faces
    cam = build_rig(StageSpec(pairs=(0,))).camera("cam0")
    rng = np.random.default_rng(2)
    motion = generate(default_runway(), body.skeleton, body.hb, 30.0)
    frames = rng.choice(motion.num_frames, 40, replace=False)
    root = np.stack([rng.uniform(1.0, 2.0, 40), motion.root_positions[frames, 1], rng.uniform(0.9, 1.9, 40)], axis=1)
    world = skin(body.match, body.skeleton, motion.local_rotations[frames], root)
    xyz = np.ascontiguousarray(world.transpose(0, 2, 1), dtype=np.float32)
    px = project_batch(xyz, pack_camera(cam, 0.5), np.zeros(2, np.int64)).transpose(0, 2, 1)
    faces = np.ascontiguousarray(body.match.faces, dtype=np.int32)
    for view in px:
        want, _ = _triangle_union(view, faces, 240, 320)
        assert want.sum() > 500
        assert np.array_equal(_fill(view, faces, 240, 320), want)


def test_representative_mesh_draws_nearly_the_matching_silhouettes(body) -> None:
    """The whole-dictionary pass ranks its representatives with the matching mesh decimated
    to 500 faces (`search.global_rep_faces`): at the matching resolution (320x240) its
    silhouettes cover nearly the same pixels as the 2000-face mesh's (mean IoU >= 0.93;
    250 faces fall to about 0.91)."""
    from estimator.body import decimate

    coarse = decimate(body.match, 500)
    assert coarse.num_faces <= 600 < body.match.num_faces
    rotations, hips, rng = _walk_postures(body, 60, 3)
    rig = build_rig(StageSpec(pairs=(0,)))
    root = np.stack([rng.uniform(1.0, 2.0, 60), hips, rng.uniform(0.5, 2.5, 60)], axis=1)
    fine_r, coarse_r = RasterRenderer(body.match.faces), RasterRenderer(coarse.faces)
    fine_v = skin(body.match, body.skeleton, rotations, root)
    coarse_v = skin(coarse, body.skeleton, rotations, root)
    ious = []
    for name in ("cam0", "cam1"):
        cam = rig.camera(name)
        a = fine_r.render(fine_v, cam, 0.5, (0, 0, 320, 240)).astype(bool)
        b = coarse_r.render(coarse_v, cam, 0.5, (0, 0, 320, 240)).astype(bool)
        ious += [(x & y).sum() / (x | y).sum() for x, y in zip(a, b, strict=True)]
    assert np.mean(ious) >= 0.93, np.mean(ious)


def test_coarser_matching_mesh_loses_little_against_the_full_body(body) -> None:
    """`search.matching_faces: 1000` (half the paper's ~2000 faces, a third less time a
    view): against the full body's silhouettes at the matching resolution (320x240), its
    mean IoU is within 0.01 of the 2000-face mesh's."""
    from estimator.body import decimate
    from estimator.config import EstimatorConfig

    cfg = EstimatorConfig.model_validate({"search": {"matching_faces": 1000}})
    coarse = decimate(body.match, cfg.search.matching_faces)
    assert coarse.num_faces <= 1100 < body.match.num_faces
    rotations, hips, rng = _walk_postures(body, 60, 3)
    rig = build_rig(StageSpec(pairs=(0,)))
    root = np.stack([rng.uniform(1.0, 2.0, 60), hips, rng.uniform(0.5, 2.5, 60)], axis=1)
    meshes = {"full": body.full, "match": body.match, "coarse": coarse}
    masks: dict[str, list[np.ndarray]] = {k: [] for k in meshes}
    for k, mesh in meshes.items():
        r, v = RasterRenderer(mesh.faces), skin(mesh, body.skeleton, rotations, root)
        for name in ("cam0", "cam1"):
            masks[k] += list(r.render(v, rig.camera(name), 0.5, (0, 0, 320, 240)).astype(bool))

    def iou(a: list[np.ndarray]) -> float:
        return float(np.mean([(x & y).sum() / (x | y).sum() for x, y in zip(a, masks["full"], strict=True)]))

    assert iou(masks["coarse"]) >= iou(masks["match"]) - 0.01, (iou(masks["coarse"]), iou(masks["match"]))
