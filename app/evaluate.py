"""Reading estimates and ground truth (JSON Lines) into `estimator.evaluation`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from app.records import read_jsonl
from estimator.evaluation import SequenceResult, evaluate_sequence


def infer_interval(rows: list[dict]) -> int:
    """The posture interval of an estimates file (frames between estimated postures)."""
    frames = [r["frame"] for r in rows if r.get("posture_estimated")]
    if len(frames) < 2:
        return 1
    return max(1, int(np.median(np.diff(frames))))


def evaluate_files(
    name: str, estimates: Path, ground_truth: Path, joints: Sequence[str], threshold_m: float
) -> SequenceResult:
    est_rows = read_jsonl(estimates)
    gt_rows = read_jsonl(ground_truth)
    if not gt_rows:
        raise ValueError(f"{ground_truth}: no ground-truth records")
    missing = [j for j in joints if j not in gt_rows[0]["joints"]]
    if missing:
        raise ValueError(f"{ground_truth}: joints {missing} are not in the ground truth")
    by_frame = {r["frame"]: r for r in gt_rows}
    n = max(by_frame) + 1
    if len(by_frame) != n:
        raise ValueError(f"{ground_truth}: frames are not 0..{n - 1} without gaps")
    gt = np.array([[by_frame[f]["joints"][j] for j in joints] for f in range(n)])
    used = [r for r in est_rows if r.get("posture_estimated") and r.get("joints") and r["frame"] < n]
    if est_rows and "posture_estimated" not in est_rows[0]:
        raise ValueError(f"{estimates}: not an estimates file written by `vfs estimate` (no posture_estimated)")
    est = np.array([[r["joints"][j] for j in joints] for r in used]).reshape(len(used), len(joints), 3)
    return evaluate_sequence(name, [r["frame"] for r in used], est, gt, infer_interval(est_rows), threshold_m)
