from __future__ import annotations

import numpy as np

from bench.depth_errors import across_sight_m


def test_across_sight_part_of_an_error() -> None:
    """An error along a camera's line of sight moves nothing in its image; one across it
    moves the joint by all of it; a slanted one by its sine."""
    centres = np.array([[0.0, 1.0, -5.0], [5.0, 1.0, 0.0], [0.0, 1.0, 5.0]])
    joint = np.array([0.0, 1.0, 0.0])
    error = np.array([0.0, 0.0, 0.2])  # towards the first and the third camera
    np.testing.assert_allclose(across_sight_m(error, joint, centres), [0.0, 0.2, 0.0], atol=1e-12)
    slanted = 0.2 * np.array([np.sin(0.3), 0.0, np.cos(0.3)])
    np.testing.assert_allclose(across_sight_m(slanted, joint, centres)[0], 0.2 * np.sin(0.3), rtol=1e-12)
