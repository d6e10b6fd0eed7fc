from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial import cKDTree

from estimator.dictionary import PostureDictionary, build_dictionary, greedy_cluster
from estimator.skeleton import DEFAULT_POSTURE_JOINTS, d1, wrap_angle
from tests.conftest import needs_shared, shared_bvh_files

angles = st.floats(-4 * math.pi, 4 * math.pi, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    vectors=arrays(np.float64, st.tuples(st.integers(1, 120), st.integers(1, 12)), elements=angles),
    threshold_deg=st.floats(1.0, 90.0),
)
def test_prototypes_pairwise_farther_than_threshold(vectors: np.ndarray, threshold_deg: float) -> None:
    thr = math.radians(threshold_deg)
    rows, labels = greedy_cluster(vectors, thr)
    protos = vectors[rows]
    pair = d1(protos[:, None], protos[None])
    np.fill_diagonal(pair, np.inf)
    assert (pair > thr).all()
    # Every posture is within the threshold of the prototype it joined.
    assert (d1(vectors, protos[labels]) <= thr + 1e-12).all()
    assert (labels[rows] == np.arange(rows.size)).all()


@given(a=angles, b=angles)
def test_d1_wraps(a: float, b: float) -> None:
    v = float(d1(np.array([a]), np.array([b])))
    assert 0 <= v <= math.pi + 1e-9
    # Adding a full turn to either angle changes nothing; d1 is symmetric.
    assert abs(float(d1(np.array([a]), np.array([b + 2 * math.pi]))) - v) < 1e-9
    assert abs(float(d1(np.array([b]), np.array([a]))) - v) < 1e-9
    w = float(wrap_angle(np.array(a)))
    assert -math.pi <= w < math.pi


def test_d1_examples() -> None:
    deg = math.radians
    assert abs(d1(np.array([deg(350)]), np.array([deg(10)])) - deg(20)) < 1e-12
    assert abs(d1(np.array([0.0, deg(5)]), np.array([deg(3), deg(-30)])) - deg(35)) < 1e-12


def test_build_and_round_trip(body, tmp_path: Path) -> None:
    from estimator.synth.choreography import default_runway, generate

    m = generate(default_runway(), body.skeleton, body.hb, 30.0)
    d = build_dictionary(body.skeleton, [m], DEFAULT_POSTURE_JOINTS, math.radians(7))
    assert 10 < d.num_prototypes < m.num_frames
    assert d.sequence_rotations.shape[0] == m.num_frames
    # Joint positions are in the body frame: the root at the origin.
    np.testing.assert_allclose(d.joints_body[:, 0], 0.0)
    p = tmp_path / "d.npz"
    d.save(p)
    d2 = PostureDictionary.load(p)
    np.testing.assert_array_equal(d2.vectors, d.vectors)
    assert d2.posture_joints == DEFAULT_POSTURE_JOINTS


@needs_shared
def test_shared_dictionary(body) -> None:
    from estimator.bvh import read_bvh
    from estimator.retarget import retarget

    motions = [retarget(read_bvh(p), body.skeleton).resample(60.0) for p in shared_bvh_files()]
    d = build_dictionary(body.skeleton, motions, DEFAULT_POSTURE_JOINTS, math.radians(7))
    # No two prototypes within 7 degrees in d1 (eq. 1): d1 is the Chebyshev distance on the
    # torus of angles, so a periodic k-d tree finds every closer pair without the 1848 x 1848
    # table of differences.
    on_torus = np.mod(d.vectors, 2 * np.pi)
    on_torus[on_torus >= 2 * np.pi] = 0.0  # np.mod rounds a tiny negative angle up to 2 pi
    assert not cKDTree(on_torus, boxsize=2 * np.pi).query_pairs(math.radians(7), p=np.inf)
    assert d.num_prototypes < sum(m.num_frames for m in motions)
