"""Where a recorded suite's failure frames lie: inside the cross-fades between a sequence's
recordings, or elsewhere.

    .venv/bin/python bench/crossfades.py --work /tmp/suite4 [--every 4] [--threshold 0.15]

Reads each sequence's `scenario.yaml`, `ground_truth.jsonl` and `estimates_every<N>.jsonl`
(written by `vfs evaluate-suite --work W --every N`) and prints, per sequence and in all,
the posture frames and failure frames inside the cross-fades and outside them. A
cross-fade is the `blend_s` seconds in which a segment is blended in over the previous
one's end (estimator/synth/scenario.py, `append_blended` and `cross_fade_frames`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from app.evaluate import evaluate_files
from estimator.evaluation import FAILURE_THRESHOLD_M
from estimator.skeleton import DEFAULT_POSTURE_JOINTS
from estimator.synth.scenario import cross_fade_frames, load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, required=True, help="a recorded suite's work folder")
    ap.add_argument("--every", type=int, default=4, help="the posture interval whose estimates to read")
    ap.add_argument(
        "--threshold", type=float, default=FAILURE_THRESHOLD_M, help="metres: a failure frame's largest joint error"
    )
    args = ap.parse_args()
    name = f"estimates_every{args.every}.jsonl"
    folders = sorted(p for p in args.work.iterdir() if (p / name).is_file() and (p / "scenario.yaml").is_file())
    if not folders:
        raise SystemExit(f"no sequence folder under {args.work} holds {name}: run `vfs evaluate-suite` first")
    totals = np.zeros(4, dtype=np.int64)  # frames inside, failures inside, frames outside, failures outside
    print(f"{'sequence':<12} {'in fades':>9} {'failing':>8} {'elsewhere':>10} {'failing':>8}")
    for folder in folders:
        scenario, _ = load_scenario(folder / "scenario.yaml")
        res = evaluate_files(
            folder.name, folder / name, folder / "ground_truth.jsonl", DEFAULT_POSTURE_JOINTS, args.threshold
        )
        if scenario.motion.bvh is None:
            raise SystemExit(f"{folder}: not a recorded (BVH) performance; cross-fades are the recorded suite's")
        fades = cross_fade_frames(scenario.motion.bvh, scenario.stage.fps)
        frames = res.evaluated_frames
        inside = np.zeros(frames.size, dtype=bool)
        inside[frames < fades.size] = fades[frames[frames < fades.size]]
        fail = res.max_error_m > args.threshold
        row = np.array([inside.sum(), (fail & inside).sum(), (~inside).sum(), (fail & ~inside).sum()])
        totals += row
        print(f"{folder.name:<12} {row[0]:>9} {row[1]:>8} {row[2]:>10} {row[3]:>8}")
    fi, ff, fo, fl = (int(x) for x in totals)
    print(
        f"all: {fi + fo} posture frames, {fi} in cross-fades ({100 * fi / (fi + fo):.1f}%); "
        f"{ff + fl} failure frames, {ff} in cross-fades ({100 * ff / max(ff + fl, 1):.1f}%)"
    )
    print(
        f"failure frames inside the cross-fades {100 * ff / max(fi, 1):.1f}% of their posture frames, "
        f"elsewhere {100 * fl / max(fo, 1):.1f}%"
    )


if __name__ == "__main__":
    main()
