from __future__ import annotations

import numpy as np
import pytest

from estimator.camera import CameraSet
from estimator.position import AreaSelector, intersect_on_plane, position_from_pixels
from estimator.synth.stage import StageSpec, build_rig


def test_two_rays_meet_exactly_on_plane_h() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        target = np.array([rng.uniform(0, 3), 0.9, rng.uniform(0, 10)])
        origins = np.array([[-2.5, 2.0, rng.uniform(-1, 8)], [5.5, 2.0, rng.uniform(-1, 8)]])
        # Rays through any point on the vertical through the target meet there on H.
        points = target + np.array([[0, rng.uniform(-0.5, 0.8), 0], [0, rng.uniform(-0.5, 0.8), 0]])
        g = intersect_on_plane(origins, points - origins, hb=0.9)
        np.testing.assert_allclose(g, target, atol=1e-9)


def test_least_squares_with_three_noisy_rays() -> None:
    target = np.array([1.5, 0.9, 4.0])
    origins = np.array([[-2.5, 2.0, 1.0], [5.5, 2.0, 1.0], [1.5, 3.0, 9.0]])
    dirs = target - origins
    g = intersect_on_plane(origins, dirs, 0.9)
    np.testing.assert_allclose(g, target, atol=1e-9)
    dirs[0, 2] += 0.05  # one ray misses: the answer stays close
    assert np.linalg.norm(intersect_on_plane(origins, dirs, 0.9) - target) < 0.1


def test_parallel_and_degenerate_rays_are_refused() -> None:
    with pytest.raises(ValueError, match="parallel"):
        intersect_on_plane(np.array([[0, 2, 0], [1, 2, 0]]), np.array([[0, -1, 1], [0, -1, 1.0]]), 0.9)
    with pytest.raises(ValueError, match="at least two"):
        intersect_on_plane(np.zeros((1, 3)), np.ones((1, 3)), 0.9)
    with pytest.raises(ValueError, match="vertical"):
        intersect_on_plane(np.array([[0, 2, 0], [1, 2, 0]]), np.array([[0, -1, 0], [0, -1, 1.0]]), 0.9)
    # A target pixel the camera model cannot undistort gives a NaN ray: no position, not NaN.
    with pytest.raises(ValueError, match="not finite"):
        intersect_on_plane(np.array([[0, 2, 0], [1, 2, 0]]), np.array([[np.nan, -1, 1], [0, -1, 1.0]]), 0.9)


def test_from_pixels_of_the_default_rig() -> None:
    rig = build_rig(StageSpec())
    g_true = np.array([1.2, 0.9, 5.3])
    names = ["cam2", "cam3"]
    px = np.array([rig.camera(n).project(g_true[None])[0] for n in names])
    np.testing.assert_allclose(position_from_pixels(rig, names, px, 0.9), g_true, atol=1e-6)


def test_area_hand_over_without_a_jump() -> None:
    rig: CameraSet = build_rig(StageSpec())
    sel = AreaSelector(rig, margin_m=0.2, blend_s=0.3)
    usable = set(rig.names)
    a0 = sel.choose(np.array([1.5, 0.9, 3.0]), usable)
    assert a0 is not None and a0.name == "area0"
    sel.smooth(a0, np.array([1.5, 0.9, 3.0]), None, 0.01)
    # Just past the border: hysteresis keeps area0.
    assert sel.choose(np.array([1.5, 0.9, 3.45]), usable) is a0
    a1 = sel.choose(np.array([1.5, 0.9, 3.7]), usable)
    assert a1 is not None and a1.name == "area1"
    # The new pair sees the performer 4 cm away from where the old pair does: no jump.
    out = sel.smooth(a1, np.array([1.5, 0.9, 3.74]), np.array([1.5, 0.9, 3.70]), 0.01)
    np.testing.assert_allclose(out, [1.5, 0.9, 3.70], atol=1e-12)
    for _ in range(40):
        out = sel.smooth(a1, np.array([1.5, 0.9, 3.74]), None, 0.01)
    np.testing.assert_allclose(out, [1.5, 0.9, 3.74], atol=1e-9)
    # A pair whose cameras are not tracking is never chosen.
    assert sel.choose(np.array([1.5, 0.9, 5.0]), {"cam0", "cam1"}).name == "area0"


def test_four_camera_area_sees_all_of_it_and_needs_two_tracking() -> None:
    """The facing-pairs rig (the paper's four-camera experiments): area 0's four cameras
    all see the whole area at the body-centre height; the area is usable while any two of
    them track, and G from any two or more of them is the same point."""
    from estimator.areas import area_problems

    rig = build_rig(StageSpec(pairs=(0,), facing_pairs=True))
    (area,) = rig.areas
    assert area.cameras == ("cam0", "cam1", "cam6", "cam7")
    assert area_problems(rig) == []
    sel = AreaSelector(rig)
    assert sel.choose(None, {"cam0", "cam7"}) is area
    assert sel.choose(None, {"cam6"}) is None
    g_true = np.array([1.1, 0.9, 2.1])
    for names in (["cam0", "cam1"], ["cam6", "cam7"], ["cam1", "cam6", "cam7"], list(area.cameras)):
        px = np.array([rig.camera(n).project(g_true[None])[0] for n in names])
        np.testing.assert_allclose(position_from_pixels(rig, names, px, 0.9), g_true, atol=1e-6)
