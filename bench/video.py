"""Decoding a grey video: read as grey directly (`app.video.open_video`) against OpenCV's
default (decoded, converted to BGR, converted back to grey), same file, interleaved rounds.

    .venv/bin/python bench/video.py [VIDEO] [--frames 200] [--rounds 3]

VIDEO defaults to the bench clip's cam0.mkv ($VFS_CACHE_DIR/bench/clip, made by `make
bench`). Prints the machine, ms per frame of each (the least of the rounds) and whether
the frames are the same.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.console.settings import get_settings
from app.video import grey, open_video


def frames_of(cap: cv2.VideoCapture, n: int) -> tuple[list[np.ndarray], float]:
    """Up to n grey frames of an open capture and the seconds a frame took."""
    out: list[np.ndarray] = []
    t = time.perf_counter()
    while len(out) < n:
        ok, img = cap.read()
        if not ok:
            break
        out.append(grey(img))
    cap.release()
    return out, (time.perf_counter() - t) / max(len(out), 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("video", nargs="?", type=Path, default=get_settings().cache_dir / "bench" / "clip" / "cam0.mkv")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    if not args.video.is_file():
        sys.exit(f"no video {args.video}: run `make bench` once (it renders the clip) or pass one")
    ways: dict[str, Callable[[], cv2.VideoCapture]] = {
        "grey directly": lambda: open_video(args.video),
        "BGR and back (OpenCV's default)": lambda: cv2.VideoCapture(str(args.video)),
    }
    best = dict.fromkeys(ways, float("inf"))
    frames: dict[str, list[np.ndarray]] = {}
    for _ in range(args.rounds):
        for name, opener in ways.items():
            frames[name], sec = frames_of(opener(), args.frames)
            best[name] = min(best[name], sec)
    a, b = frames.values()
    same = len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    print(f"machine: {os.cpu_count()} cores, load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{args.video}: {len(a)} frames, least of {args.rounds} rounds")
    for name, sec in best.items():
        print(f"  {name:34s} {sec * 1e3:6.2f} ms a frame")
    print(f"  the same frames: {same}")


if __name__ == "__main__":
    main()
