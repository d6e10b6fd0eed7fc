"""Variations of a recorded motion: the same movement performed a little differently.

Used for the recorded benchmark suite's dictionaries (the procedural suite varies its
choreography's parameters instead): every joint's local rotation angle scaled by its own
gain, a constant per-joint offset, and another tempo and sampling phase, so that no
dictionary frame equals a tested one. Angles in degrees, times in seconds.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from estimator.retarget import Motion


def vary_motion(
    motion: Motion,
    rng: np.random.Generator,
    gain: tuple[float, float] = (0.85, 1.15),
    jitter_deg: float = 3.0,
    speed: tuple[float, float] = (0.9, 1.1),
    fps: float | None = None,
) -> Motion:
    """A variation of `motion`, sampled at `fps` (default: its own rate).

    Every non-root joint's rotation vector is scaled by a gain drawn from `gain` and then
    offset by a fixed random rotation of at most `jitter_deg`; the root keeps its heading
    and gets only the offset. The tempo is scaled by a factor from `speed` and sampling
    starts at a random phase within the first frame.
    """
    F, J = motion.local_rotations.shape[:2]
    if F < 2:
        raise ValueError(f"{motion.source}: a variation needs at least 2 frames")
    rate = 1.0 / motion.frame_time if fps is None else fps
    tempo = float(rng.uniform(*speed))
    t_src = np.arange(F) * motion.frame_time
    phase = float(rng.uniform(0.0, 1.0 / rate))
    t_new = np.arange(phase, t_src[-1] / tempo, 1.0 / rate) * tempo
    gains = np.asarray(rng.uniform(gain[0], gain[1], size=J))
    gains[0] = 1.0
    axes = rng.normal(size=(J, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    offsets = Rotation.from_rotvec(axes * np.radians(rng.uniform(0.0, jitter_deg, size=(J, 1))))
    rots = np.empty((t_new.size, J, 3, 3))
    for j in range(J):
        r = Slerp(t_src, Rotation.from_matrix(motion.local_rotations[:, j]))(t_new)
        if gains[j] != 1.0:
            r = Rotation.from_rotvec(r.as_rotvec() * gains[j])
        rots[:, j] = (r * offsets[j]).as_matrix()
    root = np.stack([np.interp(t_new, t_src, motion.root_positions[:, k]) for k in range(3)], axis=1)
    return Motion(rots, root, 1.0 / rate, f"{motion.source} (variation)")
