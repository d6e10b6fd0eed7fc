"""Every video the product reads and writes: grey frames through OpenCV's FFmpeg backend,
synchronised frame sets of several cameras, the empty-stage clip beside a camera's
footage, and the lossless grey FFV1 files `vfs synth` writes.

OpenCV converts every decoded frame to BGR, and the pipeline converts it back to grey.
For videos stored grey (the FFV1 files `vfs synth` writes: pixel format Y800), both
conversions are skipped by asking the backend for the decoded frame as it is: the same
pixels (a grey frame's B, G and R are equal, and OpenCV's grey weights sum to one in its
fixed point), in less time a frame than with the conversions
(`bench/video.py`; the decoding itself is the rest). Other videos (colour, or planar YUV
formats the backend does not hand out raw) are read as before.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from estimator.frames import FrameSet

#: File suffixes read as videos (anything else given as footage is an image folder).
VIDEO_SUFFIXES = (".mkv", ".mp4", ".avi", ".mov", ".webm")

#: What `vfs synth` writes: lossless grey FFV1 in Matroska (OpenCV reads it back exactly).
VIDEO_FOURCC = "FFV1"
VIDEO_EXT = ".mkv"

#: The codec pixel format of grey 8-bit video, as OpenCV reports it (a fourcc).
_GREY8 = cv2.VideoWriter.fourcc(*"Y800")


def open_video(path: str | Path) -> cv2.VideoCapture:
    """A capture of `path` that reads grey videos as (H, W) uint8 frames directly (not
    opened if OpenCV cannot read the file: check `isOpened`)."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened() or int(cap.get(cv2.CAP_PROP_CODEC_PIXEL_FORMAT)) != _GREY8:
        return cap
    cap.release()
    # The backend warns that raw frames are only tested for a few formats; GRAY8 is one.
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        return cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, [cv2.CAP_PROP_CONVERT_RGB, 0])
    finally:
        cv2.utils.logging.setLogLevel(level)


def grey(img: np.ndarray) -> np.ndarray:
    """(H, W) uint8 of a decoded frame, grey already or BGR."""
    if img.ndim == 3 and img.shape[2] == 1:
        return img[..., 0]
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def read_frames(path: str | Path, limit: int | None = None) -> list[np.ndarray]:
    """The first `limit` (default: all) frames of a video as (H, W) uint8 grey images;
    ValueError when OpenCV cannot open it or it holds no frames."""
    cap = open_video(path)
    if not cap.isOpened():
        raise ValueError(f"cannot open video {path} (is it a video OpenCV can read?)")
    out: list[np.ndarray] = []
    while limit is None or len(out) < limit:
        ok, img = cap.read()
        if not ok:
            break
        out.append(grey(img))
    cap.release()
    if not out:
        raise ValueError(f"video {path} holds no frames")
    return out


def frame_sets(videos: dict[str, Path], fps: float) -> Iterator[FrameSet]:
    """Frame sets of synchronised videos (camera name -> video), frame f at f / fps
    seconds, stopping at the shortest."""
    caps = {n: open_video(p) for n, p in videos.items()}
    for n, c in caps.items():
        if not c.isOpened():
            raise ValueError(f"cannot open video {videos[n]} for camera {n}")
    try:
        f = 0
        while True:
            imgs = {}
            for n, c in caps.items():
                ok, img = c.read()
                if not ok:
                    return
                imgs[n] = grey(img)
            yield FrameSet(f, f / fps, imgs)
            f += 1
    finally:
        for c in caps.values():
            c.release()


def video_frame_count(path: str | Path) -> int:
    """Frames the container says it holds (0 when it does not say)."""
    cap = cv2.VideoCapture(str(path))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    return n


def background_clip(footage: str | Path, camera: str) -> Path | None:
    """The empty-stage clip of `camera` beside its footage (`background_<camera>.<video
    suffix>` in the same folder), or None."""
    folder = Path(footage).parent
    for suffix in VIDEO_SUFFIXES:
        p = folder / f"background_{camera}{suffix}"
        if p.is_file():
            return p
    return None


def open_writer(path: Path, fps: float, size_wh: tuple[int, int]) -> cv2.VideoWriter:
    """A writer of grey FFV1 frames (`VIDEO_FOURCC`); RuntimeError when OpenCV cannot."""
    fourcc = cv2.VideoWriter.fourcc(*VIDEO_FOURCC)
    w = cv2.VideoWriter(str(path), fourcc, fps, size_wh, False)
    if not w.isOpened():
        raise RuntimeError(f"OpenCV cannot write {VIDEO_FOURCC} video to {path}; is its FFmpeg backend present?")
    return w
