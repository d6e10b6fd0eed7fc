"""Which failure frames two suite runs share: whether a change of a few failure frames is the
change's or the churn between any two runs of nearby settings.

    .venv/bin/python bench/failure_overlap.py --work W1 --other W2 [--every 4]

W1 and W2 are work folders of `vfs evaluate-suite` over the same suite (a `cp -al` copy per
setting). For every sequence both hold, reads `ground_truth.jsonl` and each folder's
`estimates_every<N>.jsonl` and puts each posture frame both estimated into one of four
groups by the suite's rule (a posture joint more than 15 cm off): both fail, only W1's
fails, only W2's fails, neither. Prints the groups' sizes and, for the frames only one run
fails, the joints whose error is largest there, most frequent first.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from app.records import read_jsonl
from estimator.evaluation import FAILURE_THRESHOLD_M
from estimator.skeleton import DEFAULT_POSTURE_JOINTS


def joint_errors(estimates: Path, truth: dict[int, dict[str, list[float]]]) -> dict[int, np.ndarray]:
    """Frame -> (J,) metres: each posture joint's error on the frames whose posture was estimated."""
    out = {}
    for r in read_jsonl(estimates):
        if r.get("posture_estimated") and r.get("joints") and r["frame"] in truth:
            est = np.array([r["joints"][j] for j in DEFAULT_POSTURE_JOINTS])
            true = np.array([truth[r["frame"]][j] for j in DEFAULT_POSTURE_JOINTS])
            out[r["frame"]] = np.linalg.norm(est - true, axis=1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True, help="the first run's work folder")
    ap.add_argument("--other", type=Path, required=True, help="the second run's work folder")
    ap.add_argument("--every", type=int, default=4, help="the posture interval both ran")
    args = ap.parse_args()
    name = f"estimates_every{args.every}.jsonl"
    for folder in (args.work, args.other):
        if not folder.is_dir():
            sys.exit(f"error: {folder} is not a folder; give two work folders of `vfs evaluate-suite`")
    sequences = sorted(
        p.name for p in args.work.iterdir() if (p / name).is_file() and (args.other / p.name / name).is_file()
    )
    if not sequences:
        sys.exit(
            f"error: no sequence has {name} in both {args.work} and {args.other}; run the suite with --every "
            f"{args.every} in each first"
        )
    groups: Counter[str] = Counter()
    worst: dict[str, Counter[str]] = {"only the first": Counter(), "only the second": Counter()}
    for seq in sequences:
        truth = {r["frame"]: r["joints"] for r in read_jsonl(args.work / seq / "ground_truth.jsonl")}
        first = joint_errors(args.work / seq / name, truth)
        second = joint_errors(args.other / seq / name, truth)
        for f in sorted(first.keys() & second.keys()):
            a, b = bool(first[f].max() > FAILURE_THRESHOLD_M), bool(second[f].max() > FAILURE_THRESHOLD_M)
            group = {(True, True): "both", (True, False): "only the first", (False, True): "only the second"}.get(
                (a, b), "neither"
            )
            groups[group] += 1
            if group in worst:
                errors = first[f] if a else second[f]
                worst[group][DEFAULT_POSTURE_JOINTS[int(np.argmax(errors))]] += 1
    print(f"{len(sequences)} sequences, posture every {args.every}, {sum(groups.values())} frames both estimated")
    print(f"  failure frames in both: {groups['both']}")
    for group, joints in worst.items():
        listed = ", ".join(f"{j} {n}" for j, n in joints.most_common())
        folder = args.work if group == "only the first" else args.other
        print(f"  {group} ({folder}): {groups[group]}; worst joint: {listed}")


if __name__ == "__main__":
    main()
