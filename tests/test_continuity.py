from __future__ import annotations

import numpy as np
import pytest

from estimator.continuity import continuity_penalty
from estimator.heading import yaw_matrices


def test_continuity_penalty_equals_the_mean_joint_distance_after_turning() -> None:
    """lambda * mean_j |R(yaw_k) q_k,j - R(yaw_last) q_last,j|, written with rotation matrices."""
    rng = np.random.default_rng(3)
    joints = rng.normal(0.0, 0.4, (50, 14, 3))
    protos = rng.integers(0, 50, 20)
    yaws = rng.uniform(-np.pi, np.pi, 20)
    last, last_yaw = 11, 0.7
    got = continuity_penalty(joints, protos, yaws, last, last_yaw, 2.5)
    ref = joints[last] @ yaw_matrices(last_yaw).T
    want = [
        2.5 * np.mean(np.linalg.norm(joints[p] @ yaw_matrices(y).T - ref, axis=1))
        for p, y in zip(protos, yaws, strict=True)
    ]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    # The last estimate itself costs nothing; turning everything alike changes nothing.
    assert continuity_penalty(joints, np.array([last]), np.array([last_yaw]), last, last_yaw, 2.5)[0] == 0.0
    np.testing.assert_allclose(continuity_penalty(joints, protos, yaws + 1.0, last, last_yaw + 1.0, 2.5), got)


def test_continuity_penalty_says_which_shape_is_wrong() -> None:
    with pytest.raises(ValueError, match=r"joints \(P, J, 3\)"):
        continuity_penalty(np.zeros((5, 14)), np.array([0]), np.array([0.0]), 0, 0.0, 1.0)
    with pytest.raises(ValueError, match="one shape"):
        continuity_penalty(np.zeros((5, 14, 3)), np.array([0, 1]), np.array([0.0]), 0, 0.0, 1.0)
