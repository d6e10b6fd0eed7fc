"""Estimate / ground-truth records in the JSON Lines schema of DESIGN.md."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

import numpy as np

from estimator.skeleton import Skeleton, forward_kinematics, quat_wxyz_from_matrix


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
