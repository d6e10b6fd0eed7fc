"""How much of a failure frame's error any camera can see: on every failure frame of a suite
run (estimates beside the footage in the work folder), the joint furthest off and, for each
camera, the part of its error across that camera's line of sight to the joint (metres at
the joint: what moves its image). An error along every line of sight moves no silhouette.

    .venv/bin/python bench/depth_errors.py --work /tmp/suite4 [--every 4] [--threshold 0.15]

Reads `<work>/<sequence>/estimates_every<N>.jsonl` as the last `vfs evaluate-suite --every N
--work <work>` left them; prints, over all failure frames, the percentiles of the largest
across-sight error over the cameras, and how often even that is under 5 and 10 cm.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from app.groundtruth import read_jsonl
from estimator.camera import CameraSet
from estimator.skeleton import DEFAULT_POSTURE_JOINTS


def across_sight_m(error_m: np.ndarray, joint_m: np.ndarray, centres_m: np.ndarray) -> np.ndarray:
    """(C,) metres: the part of `error_m` (3,) across each line of sight from `centres_m`
    (C, 3) to `joint_m` (3,)."""
    sight = joint_m[None] - centres_m
    sight /= np.linalg.norm(sight, axis=1, keepdims=True)
    along = sight @ error_m
    return np.linalg.norm(error_m[None] - along[:, None] * sight, axis=1)


def failure_frames(folder: Path, every: int, threshold_m: float) -> list[tuple[str, float, float]]:
    """(joint, error m, largest across-sight error m) per failure frame of one sequence."""
    est_path = folder / f"estimates_every{every}.jsonl"
    if not est_path.is_file():
        raise SystemExit(f"{est_path}: missing; run vfs evaluate-suite --work {folder.parent} --every {every} first")
    truth = {r["frame"]: r for r in read_jsonl(folder / "ground_truth.jsonl")}
    centres = np.stack([c.center_world for c in CameraSet.load(folder / "cameras.json").cameras])
    out = []
    for r in read_jsonl(est_path):
        if not r.get("posture_estimated") or not r.get("joints") or r["frame"] not in truth:
            continue
        gt = np.array([truth[r["frame"]]["joints"][j] for j in DEFAULT_POSTURE_JOINTS])
        est = np.array([r["joints"][j] for j in DEFAULT_POSTURE_JOINTS])
        err = np.linalg.norm(est - gt, axis=1)
        k = int(np.argmax(err))
        if err[k] <= threshold_m:
            continue
        seen = across_sight_m(est[k] - gt[k], gt[k], centres)
        out.append((DEFAULT_POSTURE_JOINTS[k], float(err[k]), float(seen.max())))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, required=True, help="the suite's work folder (vfs evaluate-suite --work)")
    ap.add_argument("--every", type=int, default=4, help="posture interval of the estimates to read")
    ap.add_argument("--threshold", type=float, default=0.15, help="failure threshold, metres")
    args = ap.parse_args()
    folders = sorted(p for p in args.work.iterdir() if (p / "ground_truth.jsonl").is_file())
    if not folders:
        raise SystemExit(f"no rendered sequences in {args.work}: run vfs evaluate-suite --work {args.work} first")
    rows = [row for f in folders for row in failure_frames(f, args.every, args.threshold)]
    if not rows:
        print("no failure frames")
        return
    err = np.array([r[1] for r in rows])
    seen = np.array([r[2] for r in rows])
    print(f"{len(rows)} failure frames in {len(folders)} sequences (posture every {args.every})")
    print(f"  error of the joint furthest off, median {100 * np.median(err):.1f} cm")
    q = np.percentile(seen, [10, 25, 50, 75, 90])
    print(
        "  largest across-sight part over the cameras, cm: "
        + ", ".join(f"p{p} {100 * v:.1f}" for p, v in zip((10, 25, 50, 75, 90), q, strict=True))
    )
    for cm in (5, 10):
        share = np.mean(seen < cm / 100)
        print(f"  under {cm} cm in every camera: {100 * share:.0f}% of failure frames")
    ratio = seen / err
    print(f"  across-sight share of the error (largest camera), median {np.median(ratio):.2f}")


if __name__ == "__main__":
    main()
