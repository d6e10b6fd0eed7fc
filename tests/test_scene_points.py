"""Camera poses from stage points the crew measured, with lenses calibrated before: the
poses of the synthetic rig from eight points clicked with half-pixel noise and one wrong
click, and clear errors for files that cannot give a pose."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from app.calibrate import cameras_from_scene_points
from app.cli import app
from estimator.calibration.intrinsics import CalibrationError, Intrinsics
from estimator.camera import CameraSet
from estimator.synth.stage import StageSpec, build_rig

# Marks on the stage floor and on two stands (metres, world; y up).
POINTS = {
    "A": [0.0, 0.0, 0.0], "B": [3.0, 0.0, 0.0], "C": [3.0, 0.0, 2.0], "D": [0.0, 0.0, 2.0],
    "E": [1.5, 0.0, 1.0], "F": [0.5, 1.8, 0.5], "G": [2.5, 1.2, 1.5], "H": [1.0, 0.9, 1.8],
}  # fmt: skip


@pytest.fixture(scope="module")
def rig() -> CameraSet:
    cams = build_rig(StageSpec(pairs=(0,)))
    return CameraSet(tuple(replace(c, dist=np.array([-0.1, 0.03, 0.0, 0.0, 0.0])) for c in cams.cameras), ())


def lenses_file(rig: CameraSet, path: Path) -> Path:
    data = {
        "kind": "vfs-intrinsics",
        "cameras": {
            c.name: {"image_size": list(c.size_wh), "K": c.K.tolist(), "dist": c.dist.tolist()} for c in rig.cameras
        },
    }
    path.write_text(json.dumps(data))
    return path


def clicked(rig: CameraSet, seed: int = 0, wrong: str | None = "E") -> dict:
    rng = np.random.default_rng(seed)
    pixels = {}
    for c in rig.cameras:
        px = c.project(np.array(list(POINTS.values()))) + rng.normal(0, 0.5, (len(POINTS), 2))
        pixels[c.name] = {n: p.tolist() for n, p in zip(POINTS, px, strict=True)}
        if wrong:
            u, v = pixels[c.name][wrong]
            pixels[c.name][wrong] = [u + 35.0, v - 20.0]
    return {"points": POINTS, "pixels": pixels}


def test_poses_from_scene_points(rig: CameraSet, tmp_path: Path) -> None:
    points = tmp_path / "points.json"
    points.write_text(json.dumps(clicked(rig)))
    from app.calibrate import load_intrinsics

    cams, report = cameras_from_scene_points(load_intrinsics(lenses_file(rig, tmp_path / "lenses.json")), points)
    for truth in rig.cameras:
        got = cams.camera(truth.name)
        assert np.linalg.norm(got.center_world - truth.center_world) < 0.02, truth.name
        assert np.degrees(np.linalg.norm(cv2.Rodrigues(got.R @ truth.R.T)[0])) < 0.2, truth.name
        assert report["cameras"][truth.name]["left_out"] == ["E"]  # the wrong click, named
        assert report["cameras"][truth.name]["rms_px"] < 1.5


def test_the_command_line_and_bad_points(rig: CameraSet, tmp_path: Path) -> None:
    lenses = lenses_file(rig, tmp_path / "lenses.json")
    points = tmp_path / "points.json"
    points.write_text(json.dumps(clicked(rig, wrong=None)))
    out = tmp_path / "cams.json"
    args = ["calibrate", "--scene-points", str(points), "--intrinsics", str(lenses), "--out", str(out)]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert CameraSet.load(out).names == rig.names
    r = CliRunner().invoke(app, ["calibrate", "--scene-points", str(points), "--out", str(tmp_path / "x.json")])
    assert r.exit_code == 2 and "--intrinsics" in r.output
    from app.calibrate import load_intrinsics

    given = load_intrinsics(lenses)
    data = clicked(rig, wrong=None)
    line = {"points": {k: [float(i), 0.0, 0.0] for i, k in enumerate(POINTS)}, "pixels": data["pixels"]}
    few = {"points": POINTS, "pixels": {n: dict(list(p.items())[:3]) for n, p in data["pixels"].items()}}
    other_cam = {"points": POINTS, "pixels": {"camX": data["pixels"]["cam0"]}}
    cases = {
        "line": (line, "on one line"),
        "few": (few, "3 scene points with pixels, at least 4"),
        "unknown camera": (other_cam, r"cameras \['camX'\] have pixels but no lens"),
        "not numbers": ({"points": POINTS | {"A": [0, "x", 0]}, "pixels": data["pixels"]}, r"points\.A"),
    }
    for name, (content, words) in cases.items():
        bad = tmp_path / f"{name}.json"
        bad.write_text(json.dumps(content))
        with pytest.raises(CalibrationError, match=words) as exc:
            cameras_from_scene_points(given, bad)
        assert str(bad) in str(exc.value), name
    assert isinstance(next(iter(given.values())), Intrinsics)
