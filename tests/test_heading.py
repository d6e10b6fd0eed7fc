from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from estimator.heading import (
    quat_multiply,
    root_heading,
    turn_about_vertical,
    turn_root,
    yaw_matrices,
    yaw_quaternions,
)
from estimator.skeleton import matrix_from_quat_wxyz, quat_wxyz_from_matrix
from estimator.skeleton import wrap_angle as wrap


@settings(max_examples=50, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-3.0, 3.0))
def test_turning_adds_to_the_heading(heading: float, pitch: float, roll: float, turn: float) -> None:
    R = Rotation.from_euler("YXZ", [heading, pitch, roll]).as_matrix()
    assert abs(wrap(root_heading(R) - heading)) < 1e-9
    turned = yaw_matrices(turn) @ R
    assert abs(wrap(root_heading(turned) - heading - turn)) < 1e-9


def test_quaternion_and_matrix_forms_agree() -> None:
    rng = np.random.default_rng(0)
    yaws = rng.uniform(-np.pi, np.pi, 20)
    np.testing.assert_allclose(matrix_from_quat_wxyz(yaw_quaternions(yaws)), yaw_matrices(yaws), atol=1e-12)
    q = quat_wxyz_from_matrix(Rotation.random(5, random_state=1).as_matrix())
    rots = np.concatenate([q, q[:2]])  # 7 "joints"
    out = turn_root(rots, 0.7)
    np.testing.assert_allclose(out[1:], rots[1:])
    np.testing.assert_allclose(
        matrix_from_quat_wxyz(out[0]), yaw_matrices(0.7) @ matrix_from_quat_wxyz(rots[0]), atol=1e-12
    )
    ident = quat_multiply(yaw_quaternions(0.3), yaw_quaternions(-0.3))
    np.testing.assert_allclose(ident, [1, 0, 0, 0], atol=1e-12)


def test_turn_about_vertical_gives_the_numbers_of_the_yaw_matrices() -> None:
    """The written-out turn equals the matrix product (einsum) it replaced, to the bit, so
    the candidates' orthographic joints (d2) did not change."""
    rng = np.random.default_rng(4)
    points = rng.normal(size=(40, 15, 3)) * 0.8
    yaw = rng.uniform(-7.0, 7.0, 40)
    yaw[:10] = 0.0
    expected = np.einsum("pab,pjb->pja", yaw_matrices(yaw), points)
    np.testing.assert_array_equal(turn_about_vertical(points, yaw), expected)
