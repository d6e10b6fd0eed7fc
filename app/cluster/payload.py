"""What a camera worker sends the fitter for each frame: `CameraResult`, a few kB.

The fit needs of each camera only its silhouette at the matching resolution and its
tracker's result (estimator/pipeline.py, `Pipeline.fit`). The silhouette travels as the
packed bits (`np.packbits`, one bit a pixel) of its bounding box, the tracking result
without the tracked points (those only draw the camera overlays).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from estimator.frames import FrameSet, Observation
from estimator.tracking import TrackState


@dataclass(frozen=True)
class CameraResult:
    """One camera's observation of one frame set.

    Attributes:
        camera: the camera's name.
        frame: frame number of the frame set.
        t: seconds, the frame set's capture time.
        mask_bits: (ceil(bh bw / 8),) uint8, the matching-resolution foreground inside
            `mask_box`, row-major, packed eight pixels a byte (`np.packbits`).
        mask_hw: (h, w) pixels of the whole matching-resolution image.
        mask_box: (x0, y0, x1, y1) pixels, the foreground's bounding box (x1, y1
            exclusive; bw = x1 - x0, bh = y1 - y0); all zero for an empty foreground.
        state: the tracker's result, without its points.
        started: (2,) pixels, the offset from the tracked points' mean to the silhouette's
            centre when tracking started on this frame, else None.
        timings_ms: "foreground", "tracking", "capture" -> milliseconds in the worker.
        done_ts: seconds, `time.time()` when the worker finished (for the hop latencies).
    """

    camera: str
    frame: int
    t: float
    mask_bits: np.ndarray
    mask_hw: tuple[int, int]
    mask_box: tuple[int, int, int, int]
    state: TrackState
    started: np.ndarray | None
    timings_ms: dict[str, float]
    done_ts: float

    def __post_init__(self) -> None:
        h, w = self.mask_hw
        x0, y0, x1, y1 = self.mask_box
        if not (0 <= x0 <= x1 <= w and 0 <= y0 <= y1 <= h):
            raise ValueError(f"camera {self.camera}, frame {self.frame}: mask_box {self.mask_box} outside {w}x{h}")
        n = (x1 - x0) * (y1 - y0)
        if self.mask_bits.dtype != np.uint8 or self.mask_bits.shape != ((n + 7) // 8,):
            raise ValueError(
                f"camera {self.camera}, frame {self.frame}: mask_bits must be ({(n + 7) // 8},) uint8 "
                f"for a {x1 - x0}x{y1 - y0} box, got {self.mask_bits.dtype} {self.mask_bits.shape}"
            )

    def mask(self) -> np.ndarray:
        """(h, w) bool, the matching-resolution foreground."""
        x0, y0, x1, y1 = self.mask_box
        out = np.zeros(self.mask_hw, dtype=bool)
        bw, bh = x1 - x0, y1 - y0
        out[y0:y1, x0:x1] = np.unpackbits(self.mask_bits, count=bw * bh).reshape(bh, bw).astype(bool)
        return out

    @property
    def payload_bytes(self) -> int:
        """Bytes of the arrays this result carries (mask, tracking), without pickling's
        framing."""
        st = self.state
        arrays = [self.mask_bits, st.position_px, st.motion_px, self.started]
        return sum(a.nbytes for a in arrays if a is not None) + (32 if st.window_px is not None else 0)


def camera_result(obs: Observation, camera: str, done_ts: float, capture_ms: float = 0.0) -> CameraResult:
    """The result of `camera` in an observation made by a one-camera `CameraObserver`."""
    small = np.ascontiguousarray(obs.matching_masks[camera], dtype=bool)
    x, y, bw, bh = cv2.boundingRect(small.view(np.uint8))
    st = obs.states[camera]
    lean = TrackState(st.active, st.position_px, st.window_px, st.motion_px, st.num_points, None)
    fs = obs.frame_set
    return CameraResult(
        camera=camera,
        frame=fs.frame,
        t=fs.t,
        mask_bits=np.packbits(small[y : y + bh, x : x + bw], axis=None),
        mask_hw=(small.shape[0], small.shape[1]),
        mask_box=(x, y, x + bw, y + bh),
        state=lean,
        started=obs.started.get(camera),
        timings_ms=dict(obs.timings_ms) | {"capture": capture_ms},
        done_ts=done_ts,
    )


def observation_of(frame: int, t: float, results: Iterable[CameraResult]) -> Observation:
    """The observation the fit takes, from the cameras' results of one frame set (those that
    arrived: a camera whose worker is restarting is missing). Per-camera timings are the
    slowest camera's, as for cameras observed side by side."""
    results = list(results)
    for r in results:
        if r.frame != frame:
            raise ValueError(f"camera {r.camera} sent frame {r.frame} for frame set {frame}")
    masks = {r.camera: r.mask() for r in results}
    timings = {k: max((r.timings_ms.get(k, 0.0) for r in results), default=0.0) for k in ("foreground", "tracking")}
    return Observation(
        frame_set=FrameSet(frame, t, {}),
        # The fit reads the matching-resolution masks only; the full ones stay on the workers.
        masks=masks,
        matching_masks=masks,
        states={r.camera: r.state for r in results},
        started={r.camera: r.started for r in results if r.started is not None},
        timings_ms=timings,
    )
