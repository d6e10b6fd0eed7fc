from __future__ import annotations

import math

import numpy as np

from estimator.config import SmoothingConfig
from estimator.smoothing import RetimedPlayback


def _sequence(F: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """A recording whose posture vector is its own time (1 degree per frame)."""
    vec = np.radians(np.arange(F, dtype=float))[:, None] * np.array([[1.0, 0.5]])
    quats = np.zeros((F, 2, 4))
    quats[..., 0] = 1.0
    return quats, vec


def test_waits_for_the_first_posture_then_follows() -> None:
    q, v = _sequence()
    pb = RetimedPlayback(q, v, 0.01, SmoothingConfig(start_d1_deg=5))
    _, st = pb.update(0.0, np.radians([40.0, 20.0]))
    assert not st.playing
    _, st = pb.update(0.01, v[1])
    assert st.playing
    # The performer moves at half the recorded speed: the playhead keeps near her.
    t = 0.01
    for k in range(2, 120):
        t += 0.01
        _, st = pb.update(t, v[k // 2] if k % 4 == 0 else None)
    assert abs(st.playhead - 60) < 8


def test_stops_while_she_holds_a_pose_and_jumps_when_out_of_order() -> None:
    q, v = _sequence()
    cfg = SmoothingConfig(start_d1_deg=5, lost_d1_deg=10, lost_s=0.2)
    pb = RetimedPlayback(q, v, 0.01, cfg)
    pb.update(0.0, v[0])
    t = 0.0
    for _ in range(100):  # holds the posture of frame 10 for a second
        t += 0.01
        _, st = pb.update(t, v[10])
    assert abs(st.playhead - 10) < 5 and st.rate < 0.5
    jumped = False
    for _ in range(40):  # now performs frame 150, far outside the window
        t += 0.01
        _, st = pb.update(t, v[150])
        jumped |= st.jumped
    assert jumped and abs(st.playhead - 150) < 10
    assert math.isfinite(st.rate)
