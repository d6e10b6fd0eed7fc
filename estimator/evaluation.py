"""Failure counting as in the paper's Table 1, plus MPJPE.

Rules (our reading of "misestimation", made measurable):
* Evaluated frames are the frames whose posture was estimated (every 4th, or every frame).
  Scheduled frames before the first estimate (the performer in view but not yet found)
  count as failure frames too, at the same rate.
* A failure frame is an evaluated frame whose largest 3D joint position error over the
  evaluated joints exceeds the threshold (0.15 m), in the world frame, so an error of the
  global position counts.
* A failure is a maximal run of consecutive failure frames.
* MPJPE: mean over evaluated frames (with an estimate) and joints of the 3D joint error.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from estimator.heading import turn_about_vertical
from estimator.skeleton import check_shape

#: Metres: a frame fails where a posture joint is further off than this (the rules above).
FAILURE_THRESHOLD_M = 0.15


@dataclass(frozen=True)
class SequenceResult:
    """One sequence: frames evaluated, failure frames, failures (runs), joint errors."""

    name: str
    frames: int
    failure_frames: int
    failures: int
    mpjpe_m: float
    max_error_m: np.ndarray  # (frames,) per evaluated frame, inf where no estimate
    #: (frames,) frame numbers of the evaluated frames: those scheduled before the first
    #: estimate, then the estimated ones
    evaluated_frames: np.ndarray

    @property
    def error_percent(self) -> float:
        return 100.0 * self.failure_frames / self.frames if self.frames else 0.0


def evaluate_sequence(
    name: str,
    estimated_frames: Sequence[int],
    estimated_joints: np.ndarray,
    truth_joints: np.ndarray,
    posture_every: int,
    threshold_m: float = FAILURE_THRESHOLD_M,
) -> SequenceResult:
    """Score one sequence.

    Args:
        estimated_frames: (E,) frame numbers whose posture was estimated, ascending.
        estimated_joints: (E, J, 3) metres, world, the estimate's joints on those frames.
        truth_joints: (F, J, 3) metres, world, ground truth of every frame 0..F-1.
        posture_every: the estimation interval (for the frames before the first estimate).
    """
    frames = np.asarray(estimated_frames, dtype=np.int64)
    est = np.asarray(estimated_joints, dtype=np.float64)
    gt = np.asarray(truth_joints, dtype=np.float64)
    if est.shape[0] != frames.size or (frames.size and est.shape[1:] != gt.shape[1:]):
        raise ValueError(f"estimates {est.shape} do not match frames {frames.shape} / ground truth {gt.shape}")
    if frames.size and frames.max() >= gt.shape[0]:
        raise ValueError(f"estimate for frame {frames.max()} but ground truth has {gt.shape[0]} frames")
    first = int(frames[0]) if frames.size else gt.shape[0]
    n_missing = len(range(0, first, posture_every))
    err = np.linalg.norm(est - gt[frames], axis=-1) if frames.size else np.zeros((0, gt.shape[1]))
    max_err = np.concatenate([np.full(n_missing, np.inf), err.max(axis=1) if err.size else np.zeros(0)])
    fail = max_err > threshold_m
    runs = int(fail[0]) + int(np.count_nonzero(fail[1:] & ~fail[:-1])) if fail.size else 0
    return SequenceResult(
        name=name,
        frames=int(fail.size),
        failure_frames=int(fail.sum()),
        failures=runs,
        mpjpe_m=float(err.mean()) if err.size else float("nan"),
        max_error_m=max_err,
        evaluated_frames=np.concatenate([np.arange(0, first, posture_every), frames]).astype(np.int64),
    )


@dataclass(frozen=True)
class TableRow:
    scenario: str
    sequences: int
    frames: int
    failures: int
    failure_frames: int
    error_percent: float
    mpjpe_cm: float


def table_rows(results: dict[str, list[SequenceResult]]) -> list[TableRow]:
    """One row per scenario and a total row (Table 1 layout)."""
    rows = []
    everything: list[SequenceResult] = []
    for scenario, seqs in results.items():
        everything += seqs
        rows.append(_row(scenario, seqs))
    if len(results) > 1:
        rows.append(_row("Total", everything))
    return rows


def _row(name: str, seqs: list[SequenceResult]) -> TableRow:
    frames = sum(s.frames for s in seqs)
    ff = sum(s.failure_frames for s in seqs)
    weights = [s.frames for s in seqs if np.isfinite(s.mpjpe_m)]
    mp = (
        float(np.average([s.mpjpe_m for s in seqs if np.isfinite(s.mpjpe_m)], weights=weights))
        if weights
        else float("nan")
    )
    return TableRow(
        name, len(seqs), frames, sum(s.failures for s in seqs), ff, 100.0 * ff / frames if frames else 0.0, 100 * mp
    )


def format_table(rows: list[TableRow]) -> str:
    head = (
        f"{'Scenario':<12} {'# Sequence':>10} {'Frames':>8} {'Failures':>9} {'Failure frames':>15} "
        f"{'Error in %':>11} {'MPJPE cm':>9}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r.scenario:<12} {r.sequences:>10} {r.frames:>8} {r.failures:>9} {r.failure_frames:>15} "
            f"{r.error_percent:>11.1f} {r.mpjpe_cm:>9.1f}"
        )
    return "\n".join(lines)


def errors_at_heading(
    protos_rel: np.ndarray, proto_heading: np.ndarray, joints_rel: np.ndarray, heading: float
) -> np.ndarray:
    """(P,) metres: each prototype's largest joint error against a posture, once turned
    from its recorded heading to hers (how close the dictionary can come at all).

    Args:
        protos_rel: (P, J, 3) metres, prototype joints relative to the root, body frame.
        proto_heading: (P,) radians, each prototype's recorded heading about +Y.
        joints_rel: (J, 3) metres, her joints relative to the root, world axes.
        heading: radians, her heading about +Y.
    """
    check_shape("protos_rel", protos_rel, (None, None, 3))
    check_shape("joints_rel", joints_rel, (protos_rel.shape[1], 3))
    turned = turn_about_vertical(protos_rel, heading - np.asarray(proto_heading, dtype=np.float64))
    out: np.ndarray = np.linalg.norm(turned - joints_rel, axis=-1).max(axis=1)
    return out
