"""`vfs synth-board` and `vfs calibrate` on a small session, and the bad-input table of
issue 6: each bad input is answered with a clear message, exit code 2 and nothing written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("boards") / "s"
    r = runner.invoke(app, ["synth-board", "--out", str(out), "--pairs", "0", "--views", "15", "--floors", "1"])
    assert r.exit_code == 0, r.output
    return out


def _copy(session: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(session, dst)
    return dst


def _calibrate(folder: Path, out: Path) -> tuple[int, str]:
    r = runner.invoke(app, ["calibrate", "--images", str(folder), "--out", str(out), "--json"])
    return r.exit_code, r.output


def test_a_small_session_calibrates(session: Path, tmp_path: Path) -> None:
    out = tmp_path / "cams.json"
    r = runner.invoke(
        app, ["calibrate", "--images", str(session), "--out", str(out), "--truth", str(session / "cameras_truth.json")]
    )
    assert r.exit_code == 0, r.output
    assert out.is_file() and out.with_suffix(".report.json").is_file()
    assert "cam0-cam1" in r.output and "against the truth" in r.output
    data = json.loads(out.read_text())
    assert [c["name"] for c in data["cameras"]] == ["cam0", "cam1"]


def test_board_not_found(session: Path, tmp_path: Path) -> None:
    folder = _copy(session, tmp_path)
    for p in (folder / "cam1").glob("*.png"):
        cv2.imwrite(str(p), np.full((480, 640), 128, np.uint8))
    code, out = _calibrate(folder, tmp_path / "c.json")
    assert code == 2 and "camera cam1: the board" in out and "found in 0 of 16 images" in out
    assert "no ArUco markers of DICT_4X4_50 found" in out and "nothing written" in out
    assert not (tmp_path / "c.json").exists()


def test_too_few_views(session: Path, tmp_path: Path) -> None:
    folder = _copy(session, tmp_path)
    for p in sorted((folder / "cam0").glob("*.png"))[:-4]:
        p.unlink()
    code, out = _calibrate(folder, tmp_path / "c.json")
    assert code == 2 and "at least 4 needed" in out and not (tmp_path / "c.json").exists()


def test_a_camera_sharing_no_view(session: Path, tmp_path: Path) -> None:
    folder = _copy(session, tmp_path)
    # cam1's images renamed: no moment in common with cam0 (and no floor view).
    for p in sorted((folder / "cam1").glob("*.png")):
        p.rename(p.with_name("late_" + p.name))
    code, out = _calibrate(folder, tmp_path / "c.json")
    assert code == 2 and "share fewer than 2 board views" in out and "cam0-cam1: 0" in out
    assert not (tmp_path / "c.json").exists()


def test_wrong_board_size(session: Path, tmp_path: Path) -> None:
    folder = _copy(session, tmp_path)
    spec = json.loads((folder / "board.json").read_text())
    spec["board"]["dictionary"] = "DICT_5X5_100"  # another board than the one printed
    (folder / "board.json").write_text(json.dumps(spec))
    code, out = _calibrate(folder, tmp_path / "c.json")
    assert code == 2 and "no ArUco markers of DICT_5X5_100" in out and not (tmp_path / "c.json").exists()
    spec["board"]["marker_m"] = 0.5  # larger than a square: not a board
    (folder / "board.json").write_text(json.dumps(spec))
    code, out = _calibrate(folder, tmp_path / "c.json")
    assert code == 2 and "board.json" in out and "marker_m" in out


def test_unreadable_image(session: Path, tmp_path: Path) -> None:
    folder = _copy(session, tmp_path)
    bad = sorted((folder / "cam0").glob("*.png"))[3]
    bad.write_bytes(b"not a png")
    code, out = _calibrate(folder, tmp_path / "c.json")
    assert code == 2 and bad.name in out and "cannot be read as an image" in out
    assert not (tmp_path / "c.json").exists()


def test_a_video_per_camera(session: Path, tmp_path: Path) -> None:
    """Synchronised videos instead of image folders: every video_step-th frame is a view."""
    from app.video import open_writer

    folder = tmp_path / "videos"
    folder.mkdir()
    spec = json.loads((session / "board.json").read_text())
    for cam in ("cam0", "cam1"):
        images = sorted((session / cam).glob("*.png"))
        first = cv2.imread(str(images[0]), cv2.IMREAD_GRAYSCALE)
        w = open_writer(folder / f"{cam}.mkv", 100.0, (first.shape[1], first.shape[0]))
        for p in images:
            w.write(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE))
        w.release()
    floor = int(spec["floor_view"].removeprefix("view"))
    spec |= {"video_step": 1, "floor_view": f"frame{floor:06d}"}
    (folder / "board.json").write_text(json.dumps(spec))
    code, out = _calibrate(folder, tmp_path / "c.json")
    assert code == 0, out
    assert sorted(json.loads(out)["cameras"]) == ["cam0", "cam1"]
    assert (folder / "cam0" / "frame000000.png").is_file()


def test_world_on_a_camera_then_set_floor(session: Path, tmp_path: Path) -> None:
    """`--world-camera cam1` (the floor view then unused), then `vfs cameras set-floor` with
    the floor photo: the cameras where the truth has them; bad photos are refused."""
    from estimator.camera import CameraSet

    out = tmp_path / "on_cam1.json"
    truth = str(session / "cameras_truth.json")
    r = runner.invoke(
        app, ["calibrate", "--images", str(session), "--out", str(out), "--world-camera", "cam1", "--truth", truth]
    )
    assert r.exit_code == 0, r.output
    assert np.allclose(CameraSet.load(out).camera("cam1").center_world, 0.0, atol=1e-9)
    spec = json.loads((session / "board.json").read_text())
    photo = next(
        f"{cam}={session / cam / (spec['floor_view'] + '.png')}"
        for cam in ("cam0", "cam1")
        if (session / cam / (spec["floor_view"] + ".png")).is_file()
    )
    origin = ",".join(str(v) for v in spec["floor_origin"])
    floor = tmp_path / "floor.json"
    args = ["cameras", "set-floor", str(out), "--board", str(session / "board.json"), "--origin", origin]
    r = runner.invoke(app, [*args, "--photo", photo, "--out", str(floor)])
    assert r.exit_code == 0, r.output
    assert "board found by" in r.output and "wrote" in r.output
    got, want = CameraSet.load(floor), CameraSet.load(session / "cameras_truth.json")
    for cam in want.cameras:
        assert np.linalg.norm(got.camera(cam.name).center_world - cam.center_world) < 0.03, cam.name
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    for photo_arg, words in (
        ("cam0", "CAMERA=PATH"),
        (f"cam0={bad}", "cannot be read as an image"),
        (f"cam7={photo.split('=', 1)[1]}", "none of the set's cameras"),
    ):
        r = runner.invoke(app, [*args, "--photo", photo_arg, "--out", str(tmp_path / "no.json")])
        assert r.exit_code == 2 and words in r.output, (photo_arg, r.output)
        assert not (tmp_path / "no.json").exists()
