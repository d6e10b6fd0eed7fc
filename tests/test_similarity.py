from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.similarity import best_shift_scores, similarity_reference


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    s=st.integers(0, 4),
    density=st.floats(0.05, 0.6),
    similarity=st.sampled_from(["paper", "iou"]),
)
def test_equals_numpy_reference_on_random_masks(seed: int, s: int, density: float, similarity: str) -> None:
    rng = np.random.default_rng(seed)
    H, W = 30, 24
    obs = rng.random((H, W)) < density
    cands = np.zeros((5, H, W), np.uint8)
    for b in range(5):  # candidates stay s pixels inside the window, as the pipeline's ROI ensures
        inner = rng.random((H - 2 * s, W - 2 * s)) < rng.uniform(0.1, 0.7)
        inner[0, 0] = True
        cands[b, s : H - s, s : W - s] = inner
    scores, shifts = best_shift_scores(cands, obs, s, similarity)
    for b in range(5):
        ref = {
            (dx, dy): similarity_reference(cands[b], obs, (dx, dy), similarity)
            for dx in range(-s, s + 1)
            for dy in range(-s, s + 1)
        }
        best = max(ref.values())
        assert abs(scores[b] - best) < 1e-12
        assert abs(ref[(int(shifts[b, 0]), int(shifts[b, 1]))] - best) < 1e-12


def test_perfect_match_scores_one() -> None:
    obs = np.zeros((20, 20), bool)
    obs[5:15, 6:12] = True
    cand = np.zeros((1, 20, 20), np.uint8)
    cand[0, 7:17, 4:10] = 1  # the same shape moved by (-2, +2)
    score, shift = best_shift_scores(cand, obs, 3)
    assert score[0] == 1.0
    assert tuple(shift[0]) == (2, -2)


def test_iou_perfect_match_scores_one_and_an_unknown_measure_is_refused() -> None:
    obs = np.zeros((20, 20), bool)
    obs[5:15, 6:12] = True
    cand = np.zeros((1, 20, 20), np.uint8)
    cand[0, 7:17, 4:10] = 1
    score, shift = best_shift_scores(cand, obs, 3, "iou")
    assert score[0] == 1.0 and tuple(shift[0]) == (2, -2)
    with pytest.raises(ValueError, match="similarity must be one of"):
        best_shift_scores(cand, obs, 3, "ncc")
