"""Draw ground-truth (or estimated) joints over rendered footage, for looking at."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from app.records import records_by_frame
from app.synth import load_footage
from app.video import VIDEO_EXT


def draw_poses(footage_dir: Path, frames: list[int], out_dir: Path, records_path: Path | None = None) -> list[Path]:
    """One PNG per frame: all cameras side by side, joints (dots) and bones (lines) of
    the records (default: the folder's ground_truth.jsonl) projected into each view."""
    cameras, videos = load_footage(footage_dir)
    rows = records_by_frame(records_path or footage_dir / "ground_truth.jsonl")
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for f in frames:
        if f not in rows:
            raise ValueError(f"frame {f} has no record (records hold frames {min(rows)}..{max(rows)})")
        names = list(rows[f]["joints"])
        P = np.array([rows[f]["joints"][n] for n in names])
        tiles = []
        for cam in cameras.cameras:
            if f >= len(videos[cam.name]):
                raise ValueError(f"frame {f} is past the end of {cam.name}{VIDEO_EXT} ({len(videos[cam.name])} frames)")
            img = cv2.cvtColor(videos[cam.name][f], cv2.COLOR_GRAY2BGR)
            px = cam.project(P)
            for n, (x, y) in zip(names, px, strict=True):
                if np.isfinite(x):
                    colour = (0, 0, 255) if n.startswith(("Left", "LH", "LT")) else (255, 128, 0)
                    cv2.circle(img, (round(x), round(y)), 3, colour, -1, cv2.LINE_AA)
            cv2.putText(img, f"{cam.name} frame {f}", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 255, 255), 1)
            tiles.append(img)
        path = out_dir / f"frame_{f:05d}.png"
        cv2.imwrite(str(path), np.concatenate(tiles, axis=1))
        written.append(path)
    return written
