from __future__ import annotations

import numpy as np

from estimator.body import skin
from estimator.render.raster import RasterRenderer
from estimator.synth.choreography import default_runway, generate
from estimator.synth.stage import StageSpec, build_rig
from tests.conftest import needs_gl


@needs_gl
def test_raster_matches_pyrender_on_200_postures(body) -> None:
    """Mean IoU >= 0.98 between the numba rasteriser and pyrender (OSMesa) at 640x480."""
    from estimator.render.gl import PyrenderRenderer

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
