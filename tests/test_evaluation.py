from __future__ import annotations

import numpy as np

from estimator.evaluation import errors_at_heading, evaluate_sequence, format_table, table_rows
from estimator.heading import yaw_matrices


def test_failures_are_runs_of_failure_frames() -> None:
    F, J = 40, 3
    gt = np.zeros((F, J, 3))
    frames = np.arange(8, F, 4)  # first estimate at frame 8: frames 0 and 4 count as failures
    est = np.zeros((frames.size, J, 3))
    est[2, 1, 0] = 0.2  # one bad frame
    est[5:7, 0, 2] = 0.16  # a run of two
    est[7, 0, 2] = 0.149  # below the threshold
    r = evaluate_sequence("x", frames, est, gt, posture_every=4, threshold_m=0.15)
    assert r.frames == frames.size + 2
    assert r.failure_frames == 2 + 1 + 2
    assert r.failures == 3
    np.testing.assert_array_equal(r.evaluated_frames, np.arange(0, F, 4))  # the scheduled 0 and 4, then the estimated
    assert r.evaluated_frames.size == r.max_error_m.size
    rows = table_rows({"A": [r], "B": [r]})
    assert rows[-1].scenario == "Total" and rows[-1].frames == 2 * r.frames
    assert "Failure frames" in format_table(rows)


def test_errors_at_heading_turn_each_prototype_to_her_heading() -> None:
    """A prototype recorded facing elsewhere matches her exactly once turned to her heading;
    the error is the largest joint distance."""
    rng = np.random.default_rng(0)
    body = rng.normal(0, 0.3, (5, 3))
    protos = np.stack([yaw_matrices(np.array([h]))[0].T @ body.T for h in (0.4, -1.0)]).transpose(0, 2, 1)
    protos[1, 2] += [0.0, 0.2, 0.0]  # the second one's third joint 0.2 m off
    err = errors_at_heading(protos, np.array([-0.4, 1.0]), body, 0.0)
    np.testing.assert_allclose(err, [0.0, 0.2], atol=1e-12)
