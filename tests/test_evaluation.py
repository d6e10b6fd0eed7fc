from __future__ import annotations

import numpy as np

from estimator.evaluation import evaluate_sequence, format_table, table_rows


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
    rows = table_rows({"A": [r], "B": [r]})
    assert rows[-1].scenario == "Total" and rows[-1].frames == 2 * r.frames
    assert "Failure frames" in format_table(rows)
