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


def test_outside_distance_of_a_projected_joint() -> None:
    """0 inside the silhouette, the distance to it outside, infinite off the image or behind
    the camera (a NaN projection)."""
    import cv2

    from bench.depth_errors import outside_px

    mask = np.zeros((20, 30), bool)
    mask[5:10, 5:10] = True
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    assert outside_px(dist, np.array([7.2, 6.8])) == 0.0
    assert abs(outside_px(dist, np.array([14.0, 7.0])) - 5.0) < 0.1
    assert outside_px(dist, np.array([40.0, 7.0])) == float("inf")
    assert outside_px(dist, np.array([np.nan, np.nan])) == float("inf")
