"""Opening videos for grey frames (OpenCV's FFmpeg backend).

OpenCV converts every decoded frame to BGR, and the pipeline converts it back to grey.
For videos stored grey (the FFV1 files `vfs synth` writes: pixel format Y800), both
conversions are skipped by asking the backend for the decoded frame as it is: the same
pixels (a grey frame's B, G and R are equal, and OpenCV's grey weights sum to one in its
fixed point), in about a fifth less time a frame than with the conversions
(`bench/video.py`; the decoding itself is the rest). Other videos (colour, or planar YUV
formats the backend does not hand out raw) are read as before.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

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
