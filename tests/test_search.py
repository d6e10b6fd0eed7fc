from __future__ import annotations

import math

import numpy as np
import pytest

from estimator.posture.search import near_postures
from estimator.skeleton import d1


@pytest.mark.parametrize("limit_deg", [5.0, 60.0, 179.0])
def test_near_postures_equals_thresholding_d1(limit_deg: float) -> None:
    """The compiled early-exit selection is eq. 1 thresholded, wrapping included."""
    rng = np.random.default_rng(int(limit_deg))
    vectors = rng.uniform(-np.pi, np.pi, (500, 63)) * rng.uniform(0.05, 1.0, (500, 1))
    vectors[7] = vectors[3] + 2 * np.pi  # the same rotation parameters, unwrapped
    for prev in (0, 3, 499):
        want = np.flatnonzero(d1(vectors, vectors[prev]) < math.radians(limit_deg))
        got = near_postures(vectors, prev, math.radians(limit_deg))
        assert np.array_equal(got, want)
        assert prev in got
    assert 7 in near_postures(vectors, 3, math.radians(limit_deg))
