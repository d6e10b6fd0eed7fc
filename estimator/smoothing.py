"""Smooth motion by re-timed playback of the recorded sequence (paper section 6.1).

The recorded sequence holds the performance's postures in order; only the timing differs
from the live performer. A playhead moves through it at a rate that keeps it in step with
the estimates:

* Start: playback begins when an estimate is within `start_d1_deg` of the first recorded
  posture; until then the first recorded posture is shown.
* Each new estimate is matched (by d1) against the recorded frames in a window around the
  playhead (0.5 s back, `window_s` ahead). The playback rate becomes the performer's own
  rate (how fast her matched frame advances, smoothed) plus gain * (matched frame -
  playhead) in seconds, clamped to [0, max_rate]: ahead of the performer it slows down (to
  a stop while she holds a pose), behind it catches up, and it does not lag when she moves
  at another speed than the recording.
* Out of order: when every frame of the window stays farther than `lost_d1_deg` from the
  estimates for `lost_s` seconds, the performer has left the recorded order; the playhead
  jumps to the best-matching frame of the whole recording and goes on from there.
* At the end of the recording the last posture is held.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimator.config import SmoothingConfig
from estimator.skeleton import d1


@dataclass(frozen=True)
class PlaybackState:
    """playhead: fractional frame of the recording; rate: playback speed (1 = recorded);
    playing: whether playback has started; jumped: a re-sync happened on this update."""

    playhead: float
    rate: float
    playing: bool
    jumped: bool = False


class RetimedPlayback:
    """`update(t, estimate_vector or None) -> (quaternions (J, 4) wxyz, state)`."""

    def __init__(
        self, sequence_quats: np.ndarray, sequence_vectors: np.ndarray, frame_time: float, config: SmoothingConfig
    ) -> None:
        if sequence_quats.shape[0] != sequence_vectors.shape[0] or sequence_quats.shape[0] == 0:
            raise ValueError("recorded sequence: rotations and posture vectors must be non-empty and of equal length")
        self.quats = np.asarray(sequence_quats, dtype=np.float64)
        self.vectors = np.asarray(sequence_vectors, dtype=np.float64)
        self.fps = 1.0 / frame_time
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.playhead = 0.0
        self.rate = 1.0
        self.playing = False
        self._last_t: float | None = None
        self._lost_since: float | None = None
        self._last_match: tuple[float, float] | None = None  # (time, frame)
        self._performer_rate = 1.0

    def posture(self, playhead: float) -> np.ndarray:
        """(J, 4) quaternions at a fractional frame (normalised lerp of neighbours)."""
        F = self.quats.shape[0]
        i = min(math.floor(playhead), F - 1)
        j = min(i + 1, F - 1)
        a = playhead - i
        qa, qb = self.quats[i], self.quats[j].copy()
        flip = np.sum(qa * qb, axis=-1) < 0
        qb[flip] *= -1
        q = (1 - a) * qa + a * qb
        return q / np.linalg.norm(q, axis=-1, keepdims=True)

    def update(self, t: float, estimate: np.ndarray | None) -> tuple[np.ndarray, PlaybackState]:
        cfg = self.config
        F = self.quats.shape[0]
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t
        jumped = False
        if not self.playing:
            if estimate is not None and d1(estimate, self.vectors[0]) < math.radians(cfg.start_d1_deg):
                self.playing = True
                self.playhead = 0.0
        else:
            self.playhead = min(self.playhead + self.rate * dt * self.fps, F - 1.0)
            if estimate is not None:
                lo = max(0, int(self.playhead - 0.5 * self.fps))
                hi = min(F, int(self.playhead + cfg.window_s * self.fps) + 1)
                dist = d1(self.vectors[lo:hi], estimate)
                k = int(np.argmin(dist))
                if dist[k] > math.radians(cfg.lost_d1_deg):
                    self._lost_since = t if self._lost_since is None else self._lost_since
                    if t - self._lost_since >= cfg.lost_s:
                        self.playhead = float(np.argmin(d1(self.vectors, estimate)))
                        self.rate = 1.0
                        self._last_match = None
                        self._lost_since = None
                        jumped = True
                else:
                    self._lost_since = None
                    match = float(lo + k)
                    if self._last_match is not None and t > self._last_match[0]:
                        inst = (match - self._last_match[1]) / ((t - self._last_match[0]) * self.fps)
                        self._performer_rate += 0.3 * (float(np.clip(inst, 0.0, cfg.max_rate)) - self._performer_rate)
                    self._last_match = (t, match)
                    ahead_s = (match - self.playhead) / self.fps
                    self.rate = float(np.clip(self._performer_rate + cfg.gain * ahead_s, 0.0, cfg.max_rate))
        return self.posture(self.playhead), PlaybackState(self.playhead, self.rate, self.playing, jumped)
