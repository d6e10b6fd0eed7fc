"""Calibration on real photos (../shared/data/calibration/real-chessboard: a hand-held 4 x 7
chessboard, two phone-like cameras in portrait, a reference calibration from a marker
system): the lenses alone, as a crew calibrates them in the workshop."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import pytest
from typer.testing import CliRunner

from app.calibrate import calibrate_intrinsics_folder, load_intrinsics
from app.cli import app
from estimator.calibration.intrinsics import CalibrationError
from tests.conftest import REPO

REAL = REPO.parent / "shared" / "data" / "calibration" / "real-chessboard"
pytestmark = pytest.mark.skipif(
    not REAL.is_dir(), reason=f"real calibration photos not found at {REAL} (only developers and CI have them)"
)
BOARD = {"board": {"kind": "chessboard", "squares_x": 5, "squares_y": 8, "square_m": 0.06, "marker_m": None}}


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The photos as a session folder: board.json and a folder per camera (links, no copies)."""
    folder = tmp_path_factory.mktemp("real_chessboard")
    for cam in ("cam01", "cam02"):
        (folder / cam).symlink_to(REAL / cam, target_is_directory=True)
    (folder / "board.json").write_text(json.dumps(BOARD))
    return folder


def test_the_lenses_of_real_photos_match_the_reference(session: Path) -> None:
    ref = json.loads((REAL / "reference.json").read_text())["cameras"]
    report = calibrate_intrinsics_folder(session)
    summary = report.summary()["cameras"]
    for cam, want in ref.items():
        got = report.intrinsics[cam]
        found = summary[cam]["detected_by"]
        assert len(found) >= 6, f"{cam}: the board found in {len(found)} of 7 photos"
        assert all(m.startswith(("classic@", "sb@")) for m in found.values())
        assert abs(got.K[0, 0] / want["fx"] - 1) < 0.015 and abs(got.K[1, 1] / want["fy"] - 1) < 0.015, got.K
        assert abs(got.K[0, 2] - want["cx"]) < 40 and abs(got.K[1, 2] - want["cy"]) < 40, got.K
        assert got.rms_px < 1.0


def test_intrinsics_only_from_the_command_line(session: Path, tmp_path: Path) -> None:
    out = tmp_path / "lenses.json"
    r = CliRunner().invoke(app, ["calibrate", "--images", str(session), "--out", str(out), "--intrinsics-only"])
    assert r.exit_code == 0, r.output
    assert "found by: classic" in r.output
    lenses = load_intrinsics(out)
    assert set(lenses) == {"cam01", "cam02"} and lenses["cam01"].size_wh == (1088, 1920)
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["intrinsics_only"] and report["cameras"]["cam02"]["rejected"]
    # Without --intrinsics-only the session needs a floor view, and says so.
    r = CliRunner().invoke(app, ["calibrate", "--images", str(session), "--out", str(tmp_path / "c.json")])
    assert r.exit_code == 2 and "--intrinsics-only" in r.output and not (tmp_path / "c.json").exists()


def test_bad_inputs_name_the_file(session: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(session, bad, symlinks=False)
    (bad / "cam01" / "view99.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(CalibrationError, match=r"view99\.jpg cannot be read as an image"):
        calibrate_intrinsics_folder(bad)
    (bad / "cam01" / "view99.jpg").unlink()
    small = cv2.resize(cv2.imread(str(bad / "cam01" / "view01.jpg")), (544, 960))
    cv2.imwrite(str(bad / "cam01" / "view98.jpg"), small)
    with pytest.raises(CalibrationError, match=r"view98\.jpg is 544x960, other images of cam01 are \(1088, 1920\)"):
        calibrate_intrinsics_folder(bad)
    lens = {"image_size": [1088, 1920], "K": [[-1600, 0, 540], [0, 1600, 960], [0, 0, 1]], "dist": [0, 0, 0, 0, 0]}
    cases = {
        "negative focal": ({"kind": "vfs-intrinsics", "cameras": {"c": lens}}, "focal lengths must be positive"),
        "not 3 x 3": ({"kind": "vfs-intrinsics", "cameras": {"c": lens | {"K": [[1, 0], [0, 1]]}}}, "cameras.c.K"),
        "other kind": ({"kind": "opencv", "cameras": {}}, "expected 'vfs-intrinsics'"),
        "a boolean": ({"kind": "vfs-intrinsics", "cameras": {"c": lens | {"image_size": [True, 1920]}}}, "image_size"),
    }
    for name, (data, words) in cases.items():
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(data))
        with pytest.raises(CalibrationError, match=words) as exc:
            load_intrinsics(path)
        assert str(path) in str(exc.value), name
