"""The continuity prior (beyond the paper; `search.continuity_weight`, off by default).

The paper picks the candidate with the best silhouette similarity alone. Where two
postures' silhouettes are alike in every view (an arm in front of the torso or behind it,
a hand beside the hip or just off it), the choice between them is left to the images'
noise, and the estimate can jump between frames although she moved smoothly. The prior
subtracts from each candidate's summed similarity

    lambda * mean over the posture joints of |q_candidate,j - q_last,j|  (metres)

where q are root-relative joint positions in world axes (each prototype turned by its
heading yaw), so of two candidates that the silhouettes score alike, the one nearer the
last estimate wins, while a posture that fits the silhouettes clearly better still wins
over a far one.
"""

from __future__ import annotations

import numpy as np

from estimator.heading import turn_about_vertical


def continuity_penalty(
    joints_rel_m: np.ndarray, protos: np.ndarray, yaws_rad: np.ndarray, last: int, last_yaw_rad: float, weight: float
) -> np.ndarray:
    """Penalty (len(protos),) to subtract from the summed similarities.

    Args:
        joints_rel_m: (P, J, 3) float metres: every prototype's posture joints relative to
            its root, body frame with world axes (as recorded, before any yaw).
        protos: (K,) int prototype indices; yaws_rad: (K,) float, the yaw each is turned by.
        last: the last estimate's prototype; last_yaw_rad: its yaw.
        weight: lambda, score per metre of mean joint distance.
    """
    if joints_rel_m.ndim != 3 or joints_rel_m.shape[2] != 3:
        raise ValueError(f"continuity_penalty needs joints (P, J, 3); got {joints_rel_m.shape}")
    protos = np.asarray(protos)
    yaws = np.asarray(yaws_rad, dtype=np.float64)
    if protos.shape != yaws.shape or protos.ndim != 1:
        raise ValueError(
            f"continuity_penalty needs protos and yaws of one shape (K,); got {protos.shape}, {yaws.shape}"
        )
    cand = turn_about_vertical(joints_rel_m[protos], yaws)
    ref = turn_about_vertical(joints_rel_m[[last]], np.array([last_yaw_rad]))
    return weight * np.linalg.norm(cand - ref, axis=2).mean(axis=1)
