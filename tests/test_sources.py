"""Frame sources, capture threads and frame-set assembly by timestamp."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.console.sources import (
    CaptureThread,
    FrameSetAssembler,
    ImageFolderSource,
    PreloadedSource,
    SourceError,
    VideoSource,
    decoded_cache_file,
    open_recorded,
)
from app.video import open_writer


def _numbered_video(path: Path, n: int, fps: float = 100.0) -> Path:
    """Frame i is uniformly grey level 2 * i (FFV1 is lossless, so it reads back exactly)."""
    w = open_writer(path, fps, (64, 48))
    for i in range(n):
        w.write(np.full((48, 64), 2 * i, np.uint8))
    w.release()
    return path


def _level(img: np.ndarray) -> int:
    return int(img[0, 0]) // 2


def test_video_source_reads_every_frame_in_order(tmp_path: Path) -> None:
    src = VideoSource(_numbered_video(tmp_path / "a.mkv", 12))
    assert src.fps == pytest.approx(100.0)
    got = []
    while (img := src.read()) is not None:
        assert img.shape == (48, 64) and img.dtype == np.uint8
        got.append(_level(img))
    assert got == list(range(12))
    src.rewind()
    first = src.read()
    assert first is not None and _level(first) == 0


def test_preloaded_footage_is_kept_decoded_for_the_next_show(tmp_path: Path) -> None:
    """The first load decodes and keeps the frames; the next maps them without decoding
    (its inner source would fail if read), the same frames, writable copies; a changed file
    gets another name."""
    video = _numbered_video(tmp_path / "a.mkv", 12)
    kept = decoded_cache_file(tmp_path / "decoded", video)
    first = PreloadedSource(VideoSource(video), "a.mkv", kept)
    first.load()

    def frames_of(src: PreloadedSource) -> list[np.ndarray]:
        out = []
        while (img := src.read()) is not None:
            out.append(img)
        return out

    assert kept.is_file() and [_level(img) for img in frames_of(first)] == list(range(12))

    class Broken(VideoSource):
        def read(self) -> np.ndarray | None:
            raise AssertionError("decoded again")

    again = PreloadedSource(Broken(video), "a.mkv", kept)
    again.load()
    frames = frames_of(again)
    assert [_level(img) for img in frames] == list(range(12))
    frames[0][0, 0] = 255  # a copy off the map, which stays as it was
    again.rewind()
    assert _level(again.read()) == 0  # type: ignore[arg-type]
    _numbered_video(video, 13)
    assert decoded_cache_file(tmp_path / "decoded", video) != kept


def test_image_folder_source_sorted_by_name(tmp_path: Path) -> None:
    for i in (2, 0, 1):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), np.full((8, 8), 10 * i, np.uint8))
    src = open_recorded(tmp_path, 25.0)
    assert isinstance(src, ImageFolderSource)
    levels = []
    while (img := src.read()) is not None:
        levels.append(int(img[0, 0]))
    assert levels == [0, 10, 20]


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: p / "missing.mkv", "does not exist"),
        (lambda p: (p / "empty").mkdir() or p / "empty", "holds no images"),
        (lambda p: (p / "x.mkv").write_text("not a video") and p / "x.mkv", "cannot open video"),
    ],
)
def test_bad_recorded_sources_say_what_is_wrong(tmp_path: Path, make, message: str) -> None:
    with pytest.raises(SourceError, match=message):
        open_recorded(make(tmp_path), 100.0)


def test_capture_is_paced_loops_and_stamps_shared_times(tmp_path: Path) -> None:
    """Twelve frames of a 5-frame 25 fps clip: never sooner than their times (paced), frame
    i stamped start + i / 25, the clip looping. Waits for the frames instead of sleeping a
    fixed window, so a busy machine only makes it slower (25 fps: a reader would have to
    stall 40 ms to skip a frame)."""
    fps, want = 25.0, 12
    video = _numbered_video(tmp_path / "a.mkv", 5, fps)
    start = time.time() + 0.05
    th = CaptureThread("cam0", VideoSource(video), loop=True, start_ts=start, queue_size=100)
    th.start()
    deadline = time.time() + 10.0
    while th.stats.captured < want and time.time() < deadline:
        time.sleep(0.005)
    reached = time.time()
    th.stop()
    th.join(2)
    frames = []
    while (f := th.frames.pop()) is not None:
        frames.append(f)
    assert len(frames) >= want, len(frames)
    assert reached >= start + (want - 1) / fps  # not faster than real time
    assert reached <= start + (want - 1) / fps + 2.0, reached - start  # nor far slower
    for i, f in enumerate(frames):
        assert f.index == i
        assert f.capture_ts == pytest.approx(start + i / fps)
        assert f.take == i // 5 and _level(f.image) == i % 5


def test_a_reader_past_the_end_counts_only_real_frames_as_late(tmp_path: Path) -> None:
    """Started a second after its start time, a 30-frame 100 fps clip is all behind: every
    frame is skipped as late, and reaching the end is not one more late frame."""
    video = _numbered_video(tmp_path / "a.mkv", 30)
    th = CaptureThread("cam0", VideoSource(video), loop=False, start_ts=time.time() - 1.0, queue_size=4)
    th.start()
    th.join(5)
    s = th.stats
    assert s.ended and s.error is None
    assert s.captured + s.late == 30 and s.late >= 29, s


def test_a_full_queue_drops_the_oldest_and_counts(tmp_path: Path) -> None:
    video = _numbered_video(tmp_path / "a.mkv", 30)
    th = CaptureThread("cam0", VideoSource(video), loop=False, start_ts=time.time(), queue_size=4)
    th.start()
    th.join(5)
    s = th.stats
    assert s.ended and s.captured + s.late == 30 and s.dropped == s.captured - 4, s
    kept = [th.frames.pop() for _ in range(4)]
    assert [f.index for f in kept if f is not None][-1] == 29


def test_assembler_pairs_by_time_and_skips_unmatched(tmp_path: Path) -> None:
    # 25 fps and a start 0.1 s ahead: a reader would have to stall 80 ms to skip a frame
    # (at 100 fps from "now" a busy machine made the threads skip, and the sets fewer).
    fps = 25.0
    a = _numbered_video(tmp_path / "a.mkv", 10, fps)
    b = _numbered_video(tmp_path / "b.mkv", 10, fps)
    start = time.time() + 0.1
    threads = {
        "a": CaptureThread("a", VideoSource(a), loop=False, start_ts=start, queue_size=100),
        # camera b starts 2 frames late: its frame i is captured with a's frame i + 2
        "b": CaptureThread("b", VideoSource(b), loop=False, start_ts=start + 2 / fps, queue_size=100),
    }
    for th in threads.values():
        th.start()
    asm = FrameSetAssembler(threads, tolerance_s=0.01)
    sets = []
    try:
        while (s := asm.next(timeout_s=1.0)) is not None:
            sets.append(s)
    finally:
        # The set-making ends with the first camera to end; the other may still be in its
        # decoder, and a daemon thread inside OpenCV at the interpreter's exit aborts it.
        for th in threads.values():
            th.stop()
            th.join(5)
    assert len(sets) == 8
    for k, s in enumerate(sets):
        assert s.frame_set.frame == k
        assert _level(s.frame_set.images["a"]) == k + 2 and _level(s.frame_set.images["b"]) == k
    assert asm.unmatched == {"a": 2, "b": 0}
    assert sets[1].frame_set.t == pytest.approx(1 / fps)


def test_live_source_opens_a_url_and_stamps_arrival_times(tmp_path: Path) -> None:
    # OpenCV opens files and stream URLs (rtsp://, http://) the same way; a file stands in here.
    from app.console.sources import LiveSource

    video = _numbered_video(tmp_path / "a.mkv", 6)
    before = time.time()
    th = CaptureThread("cam0", LiveSource(str(video), 100.0), loop=False, start_ts=0.0, queue_size=10)
    th.start()
    th.join(5)
    assert th.stats.error and "stopped delivering" in th.stats.error  # a live source must not end
    frames = [th.frames.pop() for _ in range(6)]
    assert [_level(f.image) for f in frames if f is not None] == list(range(6))
    assert all(f is not None and f.capture_ts >= before for f in frames)
    with pytest.raises(SourceError, match="cannot open live camera"):
        LiveSource(str(tmp_path / "nothing.mkv"), 100.0)


@pytest.mark.parametrize("paths", [{"cam0": "a\x00b.mkv"}, {"cam\x14": "a.mkv"}, {"cam0": "\ud91b.mkv"}])
def test_a_recorded_source_with_a_path_no_file_can_have_is_refused_naming_the_camera(paths: dict[str, str]) -> None:
    from pydantic import ValidationError

    from app.console.show_spec import RecordedSourceSpec

    with pytest.raises(ValidationError, match="camera"):
        RecordedSourceSpec(kind="recorded", paths=paths)
