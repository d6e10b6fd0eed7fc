"""Reading videos as grey frames (app/video.py)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from app.video import grey, open_video, open_writer


def _frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    return [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(n)]


def test_grey_ffv1_is_read_grey_and_exact(tmp_path: Path) -> None:
    """The grey FFV1 files `vfs synth` writes come back as (H, W) uint8, pixel for pixel,
    and as OpenCV's default BGR-and-back reading gives them."""
    path = tmp_path / "cam0.mkv"
    w = open_writer(path, 100.0, (64, 48))
    written = _frames(5)
    for f in written:
        w.write(f)
    w.release()
    cap = open_video(path)
    assert cap.isOpened()
    got = []
    while (r := cap.read())[0]:
        assert r[1].shape == (48, 64) and r[1].dtype == np.uint8
        got.append(r[1])
    default = cv2.VideoCapture(str(path))
    assert len(got) == len(written) == 5
    for a, b in zip(got, written, strict=True):
        ok, img = default.read()
        assert ok and img.ndim == 3
        assert np.array_equal(a, b) and np.array_equal(grey(img), b)


def test_colour_video_is_read_through_bgr(tmp_path: Path) -> None:
    path = tmp_path / "colour.mkv"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"FFV1"), 25.0, (64, 48), True)
    frame = np.dstack(_frames(3))
    w.write(frame)
    w.release()
    ok, img = open_video(path).read()
    assert ok and img.shape == (48, 64, 3)
    assert np.array_equal(grey(img), cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))


def test_a_missing_file_does_not_open(tmp_path: Path) -> None:
    assert not open_video(tmp_path / "none.mkv").isOpened()
