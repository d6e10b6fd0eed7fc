"""A motion resampled at a fixed rate: root positions interpolated linearly, joint rotations
by spherical linear interpolation (scipy's Slerp), so that a take whose frames came at
uneven times (a show that skipped frame sets) plays at the rate a renderer asks for."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from estimator.skeleton import check_shape


def fixed_rate_times(start_s: float, end_s: float, fps: float) -> np.ndarray:
    """(N,) seconds: start_s, start_s + 1/fps, ... up to end_s (its last frame at or before)."""
    if not fps > 0 or not np.isfinite(fps):
        raise ValueError(f"fixed_rate_times: fps must be positive, got {fps}")
    if end_s < start_s:
        raise ValueError(f"fixed_rate_times: end {end_s} s lies before start {start_s} s")
    n = int(np.floor((end_s - start_s) * fps + 1e-9)) + 1
    return start_s + np.arange(n) / fps


def resample_motion(
    times_s: np.ndarray, root_m: np.ndarray, rotations_wxyz: np.ndarray, new_times_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Root positions (N, 3) metres and local rotations (N, J, 4) wxyz at `new_times_s`, from
    a motion at strictly increasing `times_s` (F,), with `root_m` (F, 3) and `rotations_wxyz`
    (F, J, 4). The new times must lie within the old ones."""
    times_s = np.asarray(times_s, dtype=np.float64)
    F = len(times_s)
    check_shape("resample_motion.root_m", root_m, (F, 3))
    check_shape("resample_motion.rotations_wxyz", rotations_wxyz, (F, None, 4))
    if F < 2 or np.any(np.diff(times_s) <= 0):
        raise ValueError("resample_motion: give two frames or more at strictly increasing times")
    new_times_s = np.asarray(new_times_s, dtype=np.float64)
    if new_times_s.min() < times_s[0] - 1e-9 or new_times_s.max() > times_s[-1] + 1e-9:
        raise ValueError(
            f"resample_motion: new times {new_times_s.min():.3f}..{new_times_s.max():.3f} s leave the motion's "
            f"{times_s[0]:.3f}..{times_s[-1]:.3f} s"
        )
    at = np.clip(new_times_s, times_s[0], times_s[-1])
    root = np.stack([np.interp(at, times_s, root_m[:, k]) for k in range(3)], axis=1)
    J = rotations_wxyz.shape[1]
    rots = np.empty((len(at), J, 4))
    for j in range(J):
        xyzw = rotations_wxyz[:, j][:, [1, 2, 3, 0]]
        out = Slerp(times_s, Rotation.from_quat(xyzw))(at).as_quat()
        rots[:, j] = out[:, [3, 0, 1, 2]]
    return root, rots
