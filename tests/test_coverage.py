"""Dictionary coverage (estimator/coverage.py, `vfs dictionary coverage`): a recording
against a dictionary built from that same recording is covered exactly, wherever and
whichever way it is danced; another motion is not, and its furthest frames are named."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from app.cli import app
from estimator.bvh import motion_from_rotations, write_bvh
from estimator.coverage import coverage
from estimator.dictionary import build_dictionary
from estimator.retarget import Motion
from estimator.skeleton import DEFAULT_POSTURE_JOINTS, matrix_from_quat_wxyz

FRAMES = 40


def sweep(body, joint: str, heading_deg: float) -> Motion:  # type: ignore[no-untyped-def]
    """`joint` bending 0 -> 90 deg about its z axis while the body walks and turns."""
    sk = body.skeleton
    R = np.tile(np.eye(3), (FRAMES, sk.num_joints, 1, 1))
    k = sk.names.index(joint)
    t = np.linspace(0.0, 1.0, FRAMES)
    R[:, k] = Rotation.from_euler("z", 90 * t[:, None], degrees=True).as_matrix()
    R[:, 0] = Rotation.from_euler("y", heading_deg + 180 * t[:, None], degrees=True).as_matrix()
    root = np.stack([2 * t, np.full(FRAMES, 0.95), -t], axis=1)
    return Motion(R, root, 1 / 30, f"{joint} sweep")


def test_a_recording_is_covered_by_its_own_dictionary_and_not_by_another(body) -> None:  # type: ignore[no-untyped-def]
    arm = sweep(body, "LeftForeArm", 0.0)
    idx = body.skeleton.indices(DEFAULT_POSTURE_JOINTS)
    exact = build_dictionary(body.skeleton, [arm], DEFAULT_POSTURE_JOINTS, 1e-9)  # every frame a prototype
    turned = sweep(body, "LeftForeArm", 70.0)  # the same dance facing elsewhere, somewhere else
    for m in (arm, turned):
        got = coverage(body.skeleton, matrix_from_quat_wxyz(exact.rotations), m.local_rotations, idx)
        assert got.joint_cm.max() < 1e-6 and got.angle_deg.max() < 1e-6
    clustered = build_dictionary(body.skeleton, [arm], DEFAULT_POSTURE_JOINTS, math.radians(7))
    got = coverage(body.skeleton, matrix_from_quat_wxyz(clustered.rotations), arm.local_rotations, idx)
    assert got.angle_deg.max() <= 7 + 1e-9  # every frame within the threshold of a prototype
    leg = sweep(body, "RightLeg", 0.0)
    got = coverage(body.skeleton, matrix_from_quat_wxyz(exact.rotations), leg.local_rotations, idx)
    assert got.joint_cm[-1] > 1.0 and got.angle_deg[-1] > 45  # a bent knee the dictionary never saw


def test_the_command_names_the_furthest_frames(body, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    body_path = tmp_path / "body.npz"
    body.save(body_path)
    files = {}
    for joint in ("LeftForeArm", "RightLeg"):
        m = sweep(body, joint, 0.0)
        files[joint] = tmp_path / f"{joint}.bvh"
        write_bvh(motion_from_rotations(body.skeleton, m.local_rotations, m.root_positions, m.frame_time), files[joint])
    runner = CliRunner()
    d = tmp_path / "arm.npz"
    build = ["dictionary", "build", "--bvh", str(files["LeftForeArm"]), "--body", str(body_path), "--out", str(d)]
    r = runner.invoke(app, [*build, "--fps", "30", "--threshold-deg", "0.01"])
    assert r.exit_code == 0, r.output
    args = ["dictionary", "coverage", "--dictionary", str(d), "--body", str(body_path), "--fps", "30"]
    r = runner.invoke(app, [*args, "--bvh", str(files["LeftForeArm"]), "--json"])
    assert r.exit_code == 0, r.output
    own = json.loads(r.output)["all"]
    assert own["joint_cm_max"] < 1e-3 and own["beyond_threshold_share"] == 0.0
    out = tmp_path / "report"
    r = runner.invoke(
        app, [*args, "--bvh", str(files["LeftForeArm"]), "--bvh", str(files["RightLeg"]), "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    report = json.loads((out / "coverage.json").read_text())
    assert report["furthest"][0]["file"].endswith("RightLeg.bvh") and report["furthest"][0]["time_s"] > 1.0
    assert (out / "coverage.png").read_bytes()[:4] == b"\x89PNG"
    r = runner.invoke(app, [*args, "--bvh", str(tmp_path / "none.bvh")])
    assert r.exit_code == 2 and "no such file" in r.output


def test_the_console_checks_coverage_of_uploaded_recordings(body, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from app.console.console import Console
    from app.console.settings import Settings
    from tests.console_env import console_client

    console = Console(Settings(data_dir=tmp_path / "data"))
    body.save(tmp_path / "body.npz")
    arm = sweep(body, "LeftForeArm", 0.0)
    build_dictionary(body.skeleton, [arm], DEFAULT_POSTURE_JOINTS, math.radians(7)).save(tmp_path / "arm.npz")
    console.store.put_asset("body", "b", tmp_path / "body.npz")
    console.store.put_asset("dictionary", "arm", tmp_path / "arm.npz")
    files = []
    for joint in ("LeftForeArm", "RightLeg"):
        m = sweep(body, joint, 30.0)
        path = tmp_path / f"{joint}.bvh"
        write_bvh(motion_from_rotations(body.skeleton, m.local_rotations, m.root_positions, m.frame_time), path)
        files.append(("files", (path.name, path.read_bytes(), "text/plain")))
    with console_client(console) as client:
        r = client.post("/api/dictionaries/arm/coverage", data={"body": "b", "fps": "30"}, files=files)
        assert r.status_code == 200, r.text
        report = r.json()
        assert report["recordings"]["LeftForeArm.bvh"]["beyond_threshold_share"] == 0.0
        assert report["recordings"]["RightLeg.bvh"]["joint_cm_max"] > 1.0
        assert report["furthest"][0]["file"] == "RightLeg.bvh"
        import base64

        assert base64.b64decode(report["histogram_png"])[:4] == b"\x89PNG"
        bad = client.post("/api/dictionaries/arm/coverage", data={"body": "b"}, files=[("files", ("a.txt", b"x"))])
        assert bad.status_code == 422 and bad.json()["field"] == "files"
        assert client.post("/api/dictionaries/none/coverage", data={"body": "b"}, files=files).status_code == 404
