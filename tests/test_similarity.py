from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.posture.contour import contour_similarity_reference, observed_contour_distance, outline
from estimator.posture.similarity import best_shift_scores, similarity_reference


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


def _brute_distance(points: np.ndarray, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """Chessboard distance of each (y, x) to the nearest of `points` (N, 2), by brute force."""
    if len(points) == 0:
        return np.full(ys.shape, np.inf)
    dy = np.abs(ys[:, None] - points[None, :, 0])
    dx = np.abs(xs[:, None] - points[None, :, 1])
    return np.maximum(dy, dx).min(axis=1)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), tau=st.integers(1, 6), dx=st.integers(-3, 3), dy=st.integers(-3, 3))
def test_contour_term_equals_brute_force_chamfer(seed: int, tau: int, dx: int, dy: int) -> None:
    """e = 1 - (mean truncated distance candidate outline -> observed outline + the
    reverse) / (2 tau), with the distances found by brute force over the outline pixels;
    window pixels the shift moves outside R count tau."""
    rng = np.random.default_rng(seed)
    H, W = 26, 22
    obs = np.zeros((H, W), bool)
    obs[rng.integers(2, 8) : rng.integers(14, 24), rng.integers(2, 8) : rng.integers(12, 20)] = True
    obs ^= rng.random((H, W)) < 0.08
    cand = np.zeros((H, W), bool)
    cand[rng.integers(4, 9) : rng.integers(12, 22), rng.integers(4, 9) : rng.integers(11, 18)] = True
    # The observed outline by its definition: a pixel of the mask with a 4-neighbour off it
    # (outside the image counts as on); the candidate's with outside the window off.
    pad_o = np.pad(obs, 1, constant_values=True)
    pad_c = np.pad(cand, 1, constant_values=False)

    def edge(p: np.ndarray) -> np.ndarray:
        inner = p[1:-1, 1:-1]
        return inner & ~(p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:])

    c_o, c_p = edge(pad_o), edge(pad_c)
    assert np.array_equal(c_o, outline(obs)) and np.array_equal(c_p, outline(cand, border_inside=False))
    distance = observed_contour_distance(obs, tau)
    oy, ox = np.nonzero(c_o)
    py, px = np.nonzero(c_p)
    # candidate outline moved by (dx, dy) -> observed outline
    qy, qx = py + dy, px + dx
    inside = (qy >= 0) & (qy < H) & (qx >= 0) & (qx < W)
    d_p = np.where(inside, np.minimum(_brute_distance(np.stack([oy, ox], 1), qy, qx), tau), tau)
    # observed outline -> candidate outline moved by (dx, dy), within the window
    back_y, back_x = oy - dy, ox - dx
    ok = (back_y >= 0) & (back_y < H) & (back_x >= 0) & (back_x < W)
    d_o = np.where(ok, np.minimum(_brute_distance(np.stack([py, px], 1), back_y, back_x), tau), tau)
    expected = 1 - (d_p.mean() + d_o.mean()) / (2 * tau)
    assert abs(contour_similarity_reference(cand, distance, (dx, dy), tau) - expected) < 1e-12


def test_contour_term_is_one_on_the_same_shape_and_falls_as_an_arm_moves_off() -> None:
    """The same outline shifted back scores 1; an 'arm' the observation holds out costs
    more the further the candidate's arm is from it (until tau)."""
    obs = np.zeros((40, 40), bool)
    obs[10:30, 12:22] = True  # torso
    obs[12:15, 22:34] = True  # arm held out to the right
    cand = np.zeros((1, 40, 40), np.uint8)
    cand[0, 11:31, 13:23] = 1
    cand[0, 13:16, 23:35] = 1  # the same, moved by (+1, +1)
    tau = 6
    distance = observed_contour_distance(obs, tau)
    score, shift = best_shift_scores(cand, obs, 2, "iou", (distance, tau, 0.5))
    assert tuple(shift[0]) == (-1, -1) and score[0] == 1.0
    terms = []
    for drop in range(0, 14, 2):  # the candidate's arm lowered by `drop` pixels
        c = np.zeros((40, 40), bool)
        c[10:30, 12:22] = True
        c[12 + drop : 15 + drop, 22:34] = True
        terms.append(contour_similarity_reference(c, distance, (0, 0), tau))
    assert terms[0] == 1.0
    assert all(a > b for a, b in pairwise(terms[:5]))  # drops 0..8 px
    assert terms[4] == terms[5] == terms[6]  # past tau + the arm's width: truncated


def test_observed_contour_distance_in_the_silhouettes_box_equals_the_whole_image() -> None:
    """Computing the distances in the silhouette's box (grown by tau + 1) gives the whole
    image's distance transform, clipped; also where the silhouette touches the border."""
    import cv2

    rng = np.random.default_rng(3)
    for touch in (False, True):
        mask = np.zeros((120, 160), bool)
        mask[40:90, 60:85] = True
        mask[50:55, 85:110] = True
        if touch:
            mask[0:30, 0:20] = True  # cut by the image's corner: no outline along the cut
        mask ^= (rng.random(mask.shape) < 0.05) & np.pad(np.ones((60, 60), bool), ((35, 25), (55, 45)))
        for tau in (1, 4, 8):
            edge = outline(mask)
            whole = np.minimum(cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_C, 3), tau)
            np.testing.assert_array_equal(observed_contour_distance(mask, tau), whole.astype(np.uint8))
    assert (observed_contour_distance(np.zeros((10, 10), bool), 5) == 5).all()
