"""Estimate and ground-truth records: one JSON object per frame, the JSON Lines schema of
docs/formats.md (`vfs estimate` and the console write estimates, `vfs synth` ground truth;
`vfs evaluate`, `vfs overlay` and `vfs preview` read either)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

import numpy as np

from estimator.frames import Estimate
from estimator.skeleton import Skeleton, forward_kinematics, quat_wxyz_from_matrix


def estimate_record(e: Estimate, names: tuple[str, ...]) -> dict[str, Any]:
    """An estimate as a record (docs/formats.md); `names`: the rig's joint names."""

    # np.round over whole arrays: the live show writes one record per frame set, and
    # Python's round per number cost it a share of its thread's time.
    def vec(v: np.ndarray | None, nd: int = 5) -> list[float] | None:
        return None if v is None else np.round(np.asarray(v, dtype=np.float64), nd).tolist()

    def per_joint(a: np.ndarray | None, nd: int) -> dict[str, list[float] | None] | None:
        if a is None:
            return None
        rows = np.round(np.asarray(a, dtype=np.float64), nd).tolist()
        return dict(zip(names, rows, strict=True))

    smoothed_pos = None
    if e.position is not None and e.smoothed_joints is not None:
        smoothed_pos = vec(e.smoothed_joints[0])
    return {
        "frame": e.frame,
        "t": round(e.t, 6),
        "position": vec(e.joints[0]) if e.joints is not None else vec(e.position),
        "position_h": vec(e.position),
        "posture_index": e.posture_index,
        "posture_estimated": e.posture_estimated,
        "posture_frame": e.posture_frame,
        "score": None if e.score is None else round(e.score, 5),
        "camera_scores": {k: round(v, 5) for k, v in e.camera_scores.items()},
        "area": e.area,
        "joints": per_joint(e.joints, 5),
        "rotations": per_joint(e.rotations, 6),
        "smoothed": {
            "position": smoothed_pos,
            "playhead": None if e.playhead is None else round(e.playhead, 3),
            "joints": per_joint(e.smoothed_joints, 5),
            "rotations": per_joint(e.smoothed_rotations, 6),
        },
        "timings_ms": {k: round(v, 3) for k, v in e.timings_ms.items()},
    }


def pose_records(
    skeleton: Skeleton,
    local_rotations: np.ndarray,
    root_positions: np.ndarray,
    frame_time: float,
    first_frame: int = 0,
) -> Iterable[dict[str, Any]]:
    """One record per frame: frame, t (s), position (Hips, m, world), joints (m, world),
    rotations (local, quaternion wxyz); posture_index and score are null for ground truth."""
    _, P = forward_kinematics(skeleton, local_rotations, root_positions)
    Q = quat_wxyz_from_matrix(local_rotations)
    for i in range(local_rotations.shape[0]):
        yield {
            "frame": first_frame + i,
            "t": round((first_frame + i) * frame_time, 6),
            "position": [round(float(v), 6) for v in P[i, 0]],
            "posture_index": None,
            "score": None,
            "joints": {n: [round(float(v), 6) for v in P[i, j]] for j, n in enumerate(skeleton.names)},
            "rotations": {n: [round(float(v), 7) for v in Q[i, j]] for j, n in enumerate(skeleton.names)},
        }


def write_jsonl(records: Iterable[dict[str, Any]], out: IO[str]) -> int:
    n = 0
    for r in records:
        out.write(json.dumps(r, separators=(",", ":")) + "\n")
        n += 1
    return n


def records_by_frame(path: str | Path) -> dict[int, dict[str, Any]]:
    """JSON Lines records (estimates or ground truth) keyed by their frame number."""
    return {r["frame"]: r for r in read_jsonl(path)}


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    rows = []
    with open(path) as f:
        for line_no, line in enumerate(f, start=1):
            line = line.strip()
            if not line:
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}:{line_no}: not valid JSON ({exc.msg})") from None
    return rows
