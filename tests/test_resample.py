"""estimator/resample.py: a motion at uneven times resampled at a fixed rate."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.resample import fixed_rate_times, resample_motion


def turn_about_y(angle_rad: np.ndarray) -> np.ndarray:
    """(N, 4) wxyz quaternions of turns about +Y."""
    return np.stack([np.cos(angle_rad / 2), 0 * angle_rad, np.sin(angle_rad / 2), 0 * angle_rad], axis=1)


def test_a_steady_turn_and_walk_land_on_the_fixed_rate_exactly() -> None:
    times = np.array([0.0, 0.013, 0.04, 0.041, 0.09, 0.1])  # a show that skipped frame sets
    speed_rad_s, walk_m_s = 2.0, np.array([1.2, 0.0, -0.4])
    root = times[:, None] * walk_m_s
    rots = np.stack([turn_about_y(speed_rad_s * times), turn_about_y(-speed_rad_s * times)], axis=1)
    new = fixed_rate_times(0.0, 0.1, 30.0)
    assert np.allclose(new, [0.0, 1 / 30, 2 / 30, 3 / 30])
    got_root, got_rots = resample_motion(times, root, rots, new)
    assert np.allclose(got_root, new[:, None] * walk_m_s)
    assert np.allclose(np.abs(np.sum(got_rots[:, 0] * turn_about_y(speed_rad_s * new), axis=1)), 1.0)
    assert np.allclose(np.abs(np.sum(got_rots[:, 1] * turn_about_y(-speed_rad_s * new), axis=1)), 1.0)


def test_bad_motions_are_refused() -> None:
    t = np.array([0.0, 0.1])
    root, rots = np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1, 1))
    with pytest.raises(ValueError, match="leave the motion"):
        resample_motion(t, root, rots, np.array([0.0, 0.2]))
    with pytest.raises(ValueError, match="strictly increasing"):
        resample_motion(np.array([0.0, 0.0]), root, rots, np.array([0.0]))
    with pytest.raises(ValueError, match="expected shape"):
        resample_motion(t, np.zeros((3, 3)), rots, np.array([0.0]))
    with pytest.raises(ValueError, match="before start"):
        fixed_rate_times(1.0, 0.5, 30.0)
