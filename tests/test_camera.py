from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from estimator.camera import Camera, CameraSet, CameraSetError, look_at
from estimator.synth.stage import StageSpec, build_rig


def _camera(dist=(0.0, 0.0, 0.0, 0.0, 0.0)) -> Camera:
    R, t = look_at(np.array([-2.5, 2.0, -1.0]), np.array([1.5, 0.9, 2.0]))
    K = np.array([[520.0, 0, 318.0], [0, 515.0, 243.0], [0, 0, 1]])
    return Camera("c", (640, 480), 100.0, K, np.array(dist), R, t)


@pytest.mark.parametrize("dist", [(0, 0, 0, 0, 0), (-0.25, 0.08, 0.001, -0.0015, -0.01)])
def test_project_backproject_round_trip(dist) -> None:
    cam = _camera(dist)
    rng = np.random.default_rng(0)
    X = np.stack([rng.uniform(0, 3, 200), rng.uniform(0, 1.8, 200), rng.uniform(0.5, 3.5, 200)], axis=1)
    px = cam.project(X)
    inside = (px[:, 0] > 0) & (px[:, 0] < 640) & (px[:, 1] > 0) & (px[:, 1] < 480)
    assert inside.mean() > 0.9
    origin, d = cam.backproject(px[inside])
    # The ray from the centre through the pixel passes through the original point.
    v = X[inside] - origin
    along = np.sum(v * d, axis=1)
    off = np.linalg.norm(v - along[:, None] * d, axis=1)
    assert off.max() < 1e-6
    assert (along > 0).all()


def test_camera_conventions() -> None:
    cam = _camera()
    np.testing.assert_allclose(cam.center_world, [-2.5, 2.0, -1.0])
    px = cam.project(np.array([[1.5, 0.9, 2.0], [1.5, 2.0, 2.0]]))
    np.testing.assert_allclose(px[0], cam.K[:2, 2], atol=1e-9)  # looks at its target
    assert px[1, 1] < px[0, 1]  # higher in the world = up in the image (smaller y)
    assert np.isnan(cam.project(np.array([[-6.0, 2.0, -5.0]]))).all()  # behind the camera


def test_save_load_round_trip(tmp_path: Path) -> None:
    rig = build_rig(StageSpec())
    p = tmp_path / "cams.json"
    rig.save(p)
    back = CameraSet.load(p)
    assert back.names == rig.names
    assert [a.cameras for a in back.areas] == [("cam0", "cam1"), ("cam2", "cam3"), ("cam4", "cam5")]
    for a, b in zip(rig.cameras, back.cameras, strict=True):
        np.testing.assert_allclose(a.R, b.R)
        np.testing.assert_allclose(a.t, b.t)
    assert back.area_at(1.5, 5.0).name == "area1"
    assert back.area_at(9.0, 5.0) is None


def _valid() -> dict:
    return build_rig(StageSpec(pairs=(0,))).to_dict()


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda d: d["cameras"][0].update(K=[[1, 0, 0], [0, 1, 0]]), "cameras.0.K"),
        (lambda d: d["cameras"][1].update(R=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]), "cameras.1.R"),
        (lambda d: d["cameras"][0].update(fps=-1), "cameras.0.fps"),
        (lambda d: d["cameras"][0].pop("t"), "cameras.0.t"),
        (lambda d: d["areas"][0].update(cameras=["cam0", "cam9"]), "cam9"),
        (lambda d: d["areas"][0].update(x_range=[3, 0]), "areas.0.x_range"),
        (lambda d: d.update(units="mm"), "units"),
    ],
)
def test_invalid_files_name_the_field(tmp_path: Path, edit, field: str) -> None:
    d = _valid()
    edit(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(CameraSetError) as info:
        CameraSet.load(p)
    assert field in str(info.value)
    assert str(p) in str(info.value)


def test_not_json(tmp_path: Path) -> None:
    p = tmp_path / "bad.json"
    p.write_text("{oops")
    with pytest.raises(CameraSetError, match="not valid JSON"):
        CameraSet.load(p)


def test_default_rig_sees_its_area() -> None:
    """Every camera of a pair sees the whole body anywhere in its area."""
    rig = build_rig(StageSpec())
    for area in rig.areas:
        for name in area.cameras:
            cam = rig.camera(name)
            for x in np.linspace(area.x_range[0] + 0.3, area.x_range[1] - 0.3, 4):
                for z in np.linspace(area.z_range[0], area.z_range[1], 5):
                    pts = np.array([[x, 0.0, z], [x, 1.8, z]])
                    px = cam.project(pts)
                    assert np.isfinite(px).all()
                    assert (px[:, 0] > 0).all() and (px[:, 0] < 640).all(), (name, x, z, px)
                    assert (px[:, 1] > 0).all() and (px[:, 1] < 480).all(), (name, x, z, px)
