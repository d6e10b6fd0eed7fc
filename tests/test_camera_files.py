"""Camera sets in other tools' files: round trips through OpenCV FileStorage and TOML, files
written here from the published layouts project known points where OpenCV does, and files
in another convention or unit are refused, naming it."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from app.camera_files import CameraFileError, export_cameras, import_cameras
from app.cli import app
from estimator.camera import CameraSet
from estimator.synth.stage import StageSpec, build_rig

POINTS = np.array([[0.0, 0.0, 0.0], [1.0, 1.5, 0.5], [-0.8, 1.0, 2.0], [0.3, 0.2, -1.0]])


@pytest.fixture(scope="module")
def rig() -> CameraSet:
    cams = build_rig(StageSpec(pairs=(0, 1)))
    dist = np.array([-0.12, 0.05, 0.001, -0.002, 0.01])
    return CameraSet(tuple(replace(c, dist=dist) for c in cams.cameras), ())


@pytest.mark.parametrize("suffix", [".yml", ".xml", ".toml"])
def test_round_trips_keep_the_cameras_to_1e_9(rig: CameraSet, tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"rig{suffix}"
    export_cameras(rig, path)
    back = import_cameras(path, fps=rig.cameras[0].fps)
    assert back.names == rig.names
    for a, b in zip(rig.cameras, back.cameras, strict=True):
        assert a.size_wh == b.size_wh
        for x, y in ((a.K, b.K), (a.dist, b.dist), (a.R, b.R), (a.t, b.t)):
            assert np.max(np.abs(x - y)) < 1e-9, (suffix, a.name)
        assert np.max(np.abs(a.project(POINTS) - b.project(POINTS))) < 1e-6


ANIPOSE = """\
[cam_0]
name = "A"
size = [ 1280, 720,]
matrix = [ [ 1000.0, 0.0, 640.0,], [ 0.0, 1001.0, 360.0,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.1, 0.02, 0.0, 0.0, 0.0,]
rotation = [ 0.1, -0.2, 0.05,]
translation = [ 120.0, -340.0, 4200.0,]

[cam_1]
name = "B"
size = [ 1280, 720,]
matrix = [ [ 990.0, 0.0, 630.0,], [ 0.0, 992.0, 350.0,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.09, 0.01, 0.0, 0.0, 0.0,]
rotation = [ -0.05, 2.9, 0.02,]
translation = [ -200.0, -300.0, 5100.0,]

[metadata]
adjusted = false
error = 0.0
"""

OPENCV = """\
%YAML:1.0
---
image_width: 800
image_height: 600
camera_name: left
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1454.03, 0., 469.791, 0., 1458.92, 180.359, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.0118792, -1.61905, -0.0128177, -0.00135465, 0. ]
rvec: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ 0.02, -0.3, 0.01 ]
tvec: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ 0.4, -1.2, 5.0 ]
"""


def test_known_files_project_as_opencv_does(tmp_path: Path) -> None:
    """An aniposelib TOML in millimetres and an OpenCV sample's YAML, written from their
    published layouts: our cameras project world points to the pixels cv2.projectPoints
    gives with the files' own numbers."""
    toml = tmp_path / "calibration.toml"
    toml.write_text(ANIPOSE)
    cams = import_cameras(toml, unit="mm")
    for cam, (rvec, tvec, K, d) in zip(
        cams.cameras,
        [
            (
                [0.1, -0.2, 0.05],
                [120.0, -340.0, 4200.0],
                [[1000, 0, 640], [0, 1001, 360], [0, 0, 1]],
                [-0.1, 0.02, 0, 0, 0],
            ),
            (
                [-0.05, 2.9, 0.02],
                [-200.0, -300.0, 5100.0],
                [[990, 0, 630], [0, 992, 350], [0, 0, 1]],
                [-0.09, 0.01, 0, 0, 0],
            ),
        ],
        strict=True,
    ):
        mm = POINTS * 1000.0
        dist = np.array([*d, 0.0, 0.0, 0.0])
        want, _ = cv2.projectPoints(mm, np.array(rvec), np.array(tvec), np.array(K, float), dist)
        assert np.max(np.abs(cam.project(POINTS) - want.reshape(-1, 2))) < 1e-6, cam.name
    yml = tmp_path / "left.yml"
    yml.write_text(OPENCV)
    (cam,) = import_cameras(yml).cameras
    assert cam.name == "left" and cam.size_wh == (800, 600)
    K = np.array([[1454.03, 0, 469.791], [0, 1458.92, 180.359], [0, 0, 1]])
    d = np.array([-0.0118792, -1.61905, -0.0128177, -0.00135465, 0.0])
    want, _ = cv2.projectPoints(POINTS, np.array([0.02, -0.3, 0.01]), np.array([0.4, -1.2, 5.0]), K, d)
    assert np.max(np.abs(cam.project(POINTS) - want.reshape(-1, 2))) < 1e-6


def test_bad_files_name_what_is_wrong(rig: CameraSet, tmp_path: Path) -> None:
    toml = tmp_path / "calibration.toml"
    toml.write_text(ANIPOSE)
    with pytest.raises(CameraFileError, match=r"looks like millimetres .*\(--unit mm\)"):
        import_cameras(toml)  # metres by default: 4.2 km away
    path = tmp_path / "rig.toml"
    export_cameras(rig, path)
    flipped = tmp_path / "flipped.toml"
    export_cameras(CameraSet(tuple(replace(c, R=c.R.T, t=c.center_world.copy()) for c in rig.cameras), ()), flipped)
    with pytest.raises(
        CameraFileError,
        match=r"looks like camera-to-world poses; .* \(--convention camera-to-world\)",
    ):
        import_cameras(flipped)
    back = import_cameras(flipped, convention="camera-to-world")
    assert np.max(np.abs(back.cameras[0].t - rig.cameras[0].t)) < 1e-9
    cases = {
        "not 3 x 3": ("matrix = [ [ 1000.0, 0.0, 640.0,], [ 0.0, 1001.0, 360.0,],]", "is 2x3, expected 3x3"),
        "not a rotation": ("rotation = [ [ 1.0, 0.0, 0.0,], [ 0.0, 2.0, 0.0,], [ 0.0, 0.0, 1.0,],]", "not a rotation"),
        "negative focal": (
            "matrix = [ [ -1000.0, 0.0, 640.0,], [ 0.0, 1001.0, 360.0,], [ 0.0, 0.0, 1.0,],]",
            "positive",
        ),
    }
    for name, (line, words) in cases.items():
        key = line.split(" = ")[0]
        text = "\n".join(line if ln.startswith(key + " = ") else ln for ln in ANIPOSE.splitlines())
        bad = tmp_path / f"{name}.toml"
        bad.write_text(text)
        with pytest.raises(CameraFileError, match=words) as exc:
            import_cameras(bad, unit="mm")
        assert str(bad) in str(exc.value), name
    with pytest.raises(CameraFileError, match="no 'camera_matrix'"):
        (tmp_path / "empty.yml").write_text("%YAML:1.0\n---\nimage_width: 800\nimage_height: 600\n")
        import_cameras(tmp_path / "empty.yml")


def test_the_command_line(rig: CameraSet, tmp_path: Path) -> None:
    src = tmp_path / "cams.json"
    rig.save(src)
    r = CliRunner().invoke(app, ["cameras", "export", str(src), "--out", str(tmp_path / "rig.toml")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["cameras", "import", str(tmp_path / "rig.toml"), "--out", str(tmp_path / "back.json")])
    assert r.exit_code == 0 and "cam0" in r.output, r.output
    assert CameraSet.load(tmp_path / "back.json").names == rig.names
    (tmp_path / "c.toml").write_text(ANIPOSE)
    r = CliRunner().invoke(app, ["cameras", "import", str(tmp_path / "c.toml"), "--out", str(tmp_path / "x.json")])
    assert r.exit_code == 2 and "--unit mm" in r.output and not (tmp_path / "x.json").exists()
    r = CliRunner().invoke(app, ["cameras", "export", str(src), "--out", str(tmp_path / "a.txt")])
    assert r.exit_code == 2 and "--format" in r.output


def qca_text(
    cams: CameraSet,
    *,
    subpixels: float = 64.0,
    mm_per_unit: float = 1000.0,
    transposed: bool = False,
    viewrotation: int = 0,
    left: int = 0,
) -> str:
    """A QTM calibration export of `cams` in the layout of Qualisys's own SDK test data
    (QTM_Parameters > calibration > cameras > camera with fov_*, transform, intrinsic), with
    the conventions app/camera_files.py documents; the keywords write it wrong on purpose."""
    rows = []
    for c in cams.cameras:
        M = np.diag([1.0, -1.0, -1.0]) @ c.R  # world -> QTM's camera frame (y up, z backwards)
        M = M.T if transposed else M
        x, y, z = (float(v) for v in c.center_world * mm_per_unit)
        w, h = c.size_wh
        rot = " ".join(f'r{i + 1}{j + 1}="{float(M[i, j])!r}"' for i in range(3) for j in range(3))
        fov = f'left="{left}" top="0" right="{left + w - 1}" bottom="{h - 1}"'
        k1, k2, p1, p2, k3 = (c.dist * subpixels).tolist()
        rows.append(
            f'<camera active="1" calibrated="true" serial="{c.name}" model="Miqus Video" '
            f'viewrotation="{viewrotation}" video_resolution="1080p">'
            f"<fov_marker {fov}/><fov_marker_max {fov}/><fov_video {fov}/><fov_video_max {fov}/>"
            f'<transform x="{x!r}" y="{y!r}" z="{z!r}" {rot}/>'
            f'<intrinsic focallength="8.0" sensorMinU="0" sensorMaxU="{w * subpixels}" sensorMinV="0" '
            f'sensorMaxV="{h * subpixels}" focalLengthU="{float(c.K[0, 0]) * subpixels!r}" '
            f'focalLengthV="{float(c.K[1, 1]) * subpixels!r}" centerPointU="{(float(c.K[0, 2]) + left) * subpixels!r}" '
            f'centerPointV="{float(c.K[1, 2]) * subpixels!r}" skew="0" radialDistortion1="{k1!r}" '
            f'radialDistortion2="{k2!r}" radialDistortion3="{k3!r}" tangentalDistortion1="{p1!r}" '
            f'tangentalDistortion2="{p2!r}"/></camera>'
        )
    return (
        '<QTM_Parameters_Ver_1.25><calibration calibrated="true" source="rig.qca" type="regular" '
        f'wandLength="601.1"><results std-dev="0.4" min-max-diff="1.2"/><cameras>{"".join(rows)}</cameras>'
        "</calibration></QTM_Parameters_Ver_1.25>\n"
    )


def test_a_qualisys_export_projects_as_the_rig_does(rig: CameraSet, tmp_path: Path) -> None:
    """A .qca.txt of the rig (a sensor window not at the sensor's corner too) imports to
    cameras that project world points to the rig's pixels."""
    path = tmp_path / "rig.qca.txt"
    path.write_text(qca_text(rig, left=16))
    back = import_cameras(path, fps=rig.cameras[0].fps)
    assert back.names == rig.names
    for a, b in zip(rig.cameras, back.cameras, strict=True):
        assert a.size_wh == b.size_wh
        assert np.max(np.abs(a.project(POINTS) - b.project(POINTS))) < 1e-6, a.name


def test_a_qualisys_camera_looks_where_qtm_says() -> None:
    """Independent of our writer: QTM's camera frame has x right, y up and looks along -z.
    A camera 3 m above the origin with the identity orientation sees the origin at its
    principal point, world +x to the right of it and world +y above it."""
    import tempfile

    text = (
        '<calibration><cameras><camera active="1" serial="top" viewrotation="0">'
        '<fov_video left="0" top="0" right="1919" bottom="1087"/>'
        '<transform x="0" y="0" z="3000" r11="1" r12="0" r13="0" r21="0" r22="1" r23="0" r31="0" r32="0" r33="1"/>'
        '<intrinsic focalLengthU="64000" focalLengthV="64000" centerPointU="61440" centerPointV="34816" '
        'radialDistortion1="0" radialDistortion2="0" tangentalDistortion1="0" tangentalDistortion2="0"/>'
        "</camera></cameras></calibration>"
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "top.qca"
        path.write_text(text)
        (cam,) = import_cameras(path).cameras
    assert cam.size_wh == (1920, 1088)
    assert np.allclose(cam.center_world, [0.0, 0.0, 3.0])
    uv = cam.project(np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, 0.3, 0.0]]))
    assert np.allclose(uv[0], [960.0, 544.0])
    assert np.allclose(uv[1], [960.0 + 100.0, 544.0])  # 1000 px focal, 0.3 m at 3 m
    assert np.allclose(uv[2], [960.0, 544.0 - 100.0])


def test_bad_qualisys_files_name_what_they_look_like(rig: CameraSet, tmp_path: Path) -> None:
    cases = {
        "metres": (qca_text(rig, mm_per_unit=1.0), "looks like metres"),
        "pixels": (qca_text(rig, subpixels=1.0), "this file holds pixels, not QTM's sub-pixel units"),
        "transposed": (qca_text(rig, transposed=True), "rotations look transposed"),
        "turned": (qca_text(rig, viewrotation=90), "viewrotation=90"),
        "no intrinsic": (qca_text(rig).replace("<intrinsic", "<lens"), r"no <intrinsic>"),
        "not xml": ("camera 1: fx 1000\n", "not a QTM calibration"),
        "entities": (
            '<?xml version="1.0"?><!DOCTYPE c [<!ENTITY a "aaaa"><!ENTITY b "&a;&a;&a;&a;">]><calibration>&b;'
            "</calibration>",
            "not a QTM calibration",
        ),
    }
    for name, (text, words) in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.qca.txt"
        path.write_text(text)
        with pytest.raises(CameraFileError, match=words) as exc:
            import_cameras(path)
        assert str(path) in str(exc.value), name
    path = tmp_path / "rig.qca"
    path.write_text(qca_text(rig))
    r = CliRunner().invoke(app, ["cameras", "import", str(path), "--out", str(tmp_path / "q.json"), "--unit", "mm"])
    assert r.exit_code == 2 and "drop --unit" in r.output and not (tmp_path / "q.json").exists()
    r = CliRunner().invoke(app, ["cameras", "import", str(path), "--out", str(tmp_path / "q.json")])
    assert r.exit_code == 0, r.output
    assert CameraSet.load(tmp_path / "q.json").names == rig.names
    with pytest.raises(CameraFileError, match="cannot write qca"):
        export_cameras(rig, tmp_path / "out.qca")
