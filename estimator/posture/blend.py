"""Postures between the dictionary's (beyond the paper; off by default).

The dictionary samples her motion at discrete postures, and on a failure frame the winner
is often a local optimum: her true posture scores higher, but no prototype near it does,
and turning single joints of the winner does not climb out (docs/estimation.md, "Beyond
the dictionary"). Blending moves every joint at once: each joint's local rotation is
interpolated on the rotation group (slerp) from the winner's towards the same joint of one
of the best-scoring other candidates, heading included, so torso, legs and arms move
together as they do between two neighbouring frames of a recording.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from estimator.skeleton import check_shape


def blended_postures(current: np.ndarray, others: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """(K T, J, 4) wxyz: per joint, slerp from `current` (J, 4) towards each of `others`
    (K, J, 4) by each of `fractions` (T,) in (0, 1) (rows: other-major, then fraction).

    A joint's blend is current * exp(t log(current^-1 other)): the shorter arc, whatever
    the signs of the two quaternions."""
    check_shape("current", current, (None, 4))
    check_shape("others", others, (None, current.shape[0], 4))
    fractions = np.asarray(fractions, dtype=np.float64)
    check_shape("fractions", fractions, (None,))
    k, j = others.shape[:2]
    a = Rotation.from_quat(np.tile(current, (k, 1)), scalar_first=True)
    rel = (a.inv() * Rotation.from_quat(others.reshape(-1, 4), scalar_first=True)).as_rotvec().reshape(k, 1, j, 3)
    steps = Rotation.from_rotvec((rel * fractions[None, :, None, None]).reshape(-1, 3))
    start = Rotation.from_quat(np.tile(current, (k * fractions.size, 1)), scalar_first=True)
    out = (start * steps).as_quat(scalar_first=True).reshape(k * fractions.size, j, 4)
    return out * np.where(out[..., :1] < 0, -1.0, 1.0)  # the project's sign: w >= 0
