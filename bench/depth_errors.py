"""How much of a failure frame's error any camera can see: on every failure frame of a suite
run (estimates beside the footage in the work folder), the joint furthest off and, for each
camera, the part of its error across that camera's line of sight to the joint (metres at
the joint: what moves its image). An error along every line of sight moves no silhouette.

    .venv/bin/python bench/depth_errors.py --work /tmp/suite4 [--every 4] [--threshold 0.15]

Reads `<work>/<sequence>/estimates_every<N>.jsonl` as the last `vfs evaluate-suite --every N
--work <work>` left them; prints, over all failure frames, the percentiles of the largest
across-sight error over the cameras, and how often even that is under 5 and 10 cm. With
`--inside`, also how often the true and the estimated joint both project inside the
observed silhouette (the default foreground of that frame, without adaptation) in every
camera that sees the error across its sight by 10 cm or more (an error the outline cannot
show), and how often the true joint is over 2 px outside it in one of them (the foreground
lost the hand); the frames are decoded, a few minutes for the whole suite.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from app.records import read_jsonl
from app.video import grey, open_video, read_frames
from estimator.camera import CameraSet
from estimator.config import SilhouetteConfig
from estimator.evaluation import FAILURE_THRESHOLD_M
from estimator.silhouette import BackgroundModel
from estimator.skeleton import DEFAULT_POSTURE_JOINTS

#: A true joint further than this from the observed silhouette was lost by the foreground
#: (not a pixel of rounding at the outline).
LOST_PX = 2.0
#: A camera "sees" an error whose part across its line of sight is at least this (metres).
SEEN_M = 0.10


def across_sight_m(error_m: np.ndarray, joint_m: np.ndarray, centres_m: np.ndarray) -> np.ndarray:
    """(C,) metres: the part of `error_m` (3,) across each line of sight from `centres_m`
    (C, 3) to `joint_m` (3,)."""
    sight = joint_m[None] - centres_m
    sight /= np.linalg.norm(sight, axis=1, keepdims=True)
    along = sight @ error_m
    return np.linalg.norm(error_m[None] - along[:, None] * sight, axis=1)


def _frames(path: Path, wanted: set[int]) -> dict[int, np.ndarray]:
    """The grey frames `wanted` of a video, in one pass without seeking."""
    cap = open_video(path)
    out: dict[int, np.ndarray] = {}
    f = 0
    while len(out) < len(wanted):
        ok, img = cap.read()
        if not ok:
            break
        if f in wanted:
            out[f] = grey(img)
        f += 1
    cap.release()
    return out


def outside_px(outside_distance: np.ndarray, pixel: np.ndarray) -> float:
    """Pixels from `pixel` to the silhouette (0 inside; inf off the image or behind the camera)."""
    if not np.all(np.isfinite(pixel)):
        return float("inf")
    x, y = round(float(pixel[0])), round(float(pixel[1]))
    inside_image = 0 <= y < outside_distance.shape[0] and 0 <= x < outside_distance.shape[1]
    return float(outside_distance[y, x]) if inside_image else float("inf")


Row = tuple[str, float, float, bool | None, bool | None]
HANDS = ("LeftHand", "RightHand")


def failure_frames(
    folder: Path, every: int, threshold_m: float, inside: bool
) -> tuple[list[Row], list[bool], list[bool]]:
    """Per failure frame of one sequence: (joint, error m, largest across-sight error m,
    both joints inside the silhouette, the true joint outside it in some such camera; None,
    None without `inside`). With `inside` also, for the failure frames and for the other
    posture frames, whether a true hand is over LOST_PX outside the silhouette in some camera
    (the base rate of a lost hand)."""
    est_path = folder / f"estimates_every{every}.jsonl"
    if not est_path.is_file():
        raise SystemExit(f"{est_path}: missing; run vfs evaluate-suite --work {folder.parent} --every {every} first")
    truth = {r["frame"]: r for r in read_jsonl(folder / "ground_truth.jsonl")}
    cams = CameraSet.load(folder / "cameras.json").cameras
    centres = np.stack([c.center_world for c in cams])
    found = []
    posture_frames: dict[int, bool] = {}  # frame -> failure frame
    for r in read_jsonl(est_path):
        if not r.get("posture_estimated") or not r.get("joints") or r["frame"] not in truth:
            continue
        gt = np.array([truth[r["frame"]]["joints"][j] for j in DEFAULT_POSTURE_JOINTS])
        est = np.array([r["joints"][j] for j in DEFAULT_POSTURE_JOINTS])
        err = np.linalg.norm(est - gt, axis=1)
        k = int(np.argmax(err))
        posture_frames[r["frame"]] = bool(err[k] > threshold_m)
        if err[k] > threshold_m:
            found.append((r["frame"], gt[k], est[k], DEFAULT_POSTURE_JOINTS[k], float(err[k])))
    masks: dict[str, dict[int, np.ndarray]] = {}  # camera -> frame -> pixels to the silhouette
    lost_on: dict[bool, list[bool]] = {True: [], False: []}
    if inside:
        config = SilhouetteConfig()
        for c in cams:
            model = BackgroundModel(read_frames(folder / f"background_{c.name}.mkv", config.background_frames), config)
            masks[c.name] = {
                f: cv2.distanceTransform((~model.foreground(img)).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
                for f, img in _frames(folder / f"{c.name}.mkv", set(posture_frames)).items()
            }
        for f, failed in posture_frames.items():
            hands = np.array([truth[f]["joints"][j] for j in HANDS])
            lost_on[failed].append(
                any(outside_px(masks[c.name][f], px) > LOST_PX for c in cams for px in c.project(hands))
            )
    out: list[Row] = []
    for f, true_m, est_m, joint, e in found:
        seen = across_sight_m(est_m - true_m, true_m, centres)
        hidden: bool | None = None
        lost: bool | None = None
        if inside:
            views = [c for c, s in zip(cams, seen, strict=True) if s >= SEEN_M]
            true_out = [outside_px(masks[c.name][f], c.project(true_m[None])[0]) for c in views]
            est_out = [outside_px(masks[c.name][f], c.project(est_m[None])[0]) for c in views]
            hidden = max(true_out + est_out, default=0.0) == 0.0  # no view that sees it: hidden too
            lost = max(true_out, default=0.0) > LOST_PX
        out.append((joint, e, float(seen.max()), hidden, lost))
    return out, lost_on[True], lost_on[False]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, required=True, help="the suite's work folder (vfs evaluate-suite --work)")
    ap.add_argument("--every", type=int, default=4, help="posture interval of the estimates to read")
    ap.add_argument("--threshold", type=float, default=FAILURE_THRESHOLD_M, help="failure threshold, metres")
    ap.add_argument("--inside", action="store_true", help="also test the joints against the observed silhouettes")
    args = ap.parse_args()
    folders = sorted(p for p in args.work.iterdir() if (p / "ground_truth.jsonl").is_file())
    if not folders:
        raise SystemExit(f"no rendered sequences in {args.work}: run vfs evaluate-suite --work {args.work} first")
    rows: list[Row] = []
    lost_fail: list[bool] = []
    lost_ok: list[bool] = []
    for f in folders:
        r, lf, lo = failure_frames(f, args.every, args.threshold, args.inside)
        rows += r
        lost_fail += lf
        lost_ok += lo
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
    if args.inside:
        hidden = np.mean([bool(r[3]) for r in rows])
        print(
            "  the true and the estimated joint both inside the observed silhouette in every camera that sees "
            f"the error by {100 * SEEN_M:.0f} cm: {100 * hidden:.0f}% of failure frames"
        )
        lost = np.mean([bool(r[4]) for r in rows])
        print(
            f"  the true joint over {LOST_PX:.0f} px outside the observed silhouette in one of those cameras "
            "(the foreground lost it): "
            f"{100 * lost:.0f}% of failure frames"
        )
        print(
            f"  a true hand over {LOST_PX:.0f} px outside the observed silhouette in some camera: "
            f"{100 * np.mean(lost_fail):.0f}% of failure frames, {100 * np.mean(lost_ok):.0f}% of the other "
            f"{len(lost_ok)} posture frames"
        )


if __name__ == "__main__":
    main()
