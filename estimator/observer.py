"""The per-camera half of a frame (paper 3 and 4.3): foreground silhouette and KLT
tracking of every camera, `observe(frame_set) -> Observation`.

Kept apart from `Pipeline` because it needs only the cameras, the backgrounds and the
configuration (no body, no dictionary), and touches only its own per-camera state: an
application can run it on another thread, or in another process
(`app/observing.py`), while the pipeline fits the frame before.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from estimator.camera import Camera, CameraSet
from estimator.config import EstimatorConfig
from estimator.frames import FrameSet, Observation
from estimator.silhouette import BackgroundModel, downscale_mask
from estimator.tracking import TargetTracker, TrackState, largest_component


def matching_size_wh(camera: Camera, scale: float) -> tuple[int, int]:
    """(width, height) pixels of the camera's image at the matching resolution `scale`."""
    return round(camera.size_wh[0] * scale), round(camera.size_wh[1] * scale)


class CameraObserver:
    """Background models and trackers of every camera.

    Args:
        cameras: calibrated cameras.
        config: algorithm parameters (silhouette, tracking, and the matching scale the
            masks are also made at).
        backgrounds: camera name -> (H, W) or (N, H, W) grey empty-stage images.
        map_cameras: how per-camera work is mapped over the cameras: the builtin `map`, or
            an executor's `map` (OpenCV and the compiled kernels release the GIL).
    """

    def __init__(
        self,
        cameras: CameraSet,
        config: EstimatorConfig,
        backgrounds: Mapping[str, np.ndarray | Sequence[np.ndarray]],
        map_cameras: Callable[..., Iterable[Any]] = map,
    ) -> None:
        missing = [c for c in cameras.names if c not in backgrounds]
        if missing:
            raise ValueError(f"no background images for cameras {missing}")
        self.cameras = cameras
        self.config = config
        self._map = map_cameras
        self.backgrounds = {n: BackgroundModel(backgrounds[n], config.silhouette) for n in cameras.names}
        self.trackers = {n: TargetTracker(config.tracking) for n in cameras.names}
        s = config.search.matching_scale
        self.matching_size_wh = {c.name: matching_size_wh(c, s) for c in cameras.cameras}

    def reset(self) -> None:
        for bg in self.backgrounds.values():
            bg.reset()
        for tr in self.trackers.values():
            tr.reset()

    def observe(self, fs: FrameSet) -> Observation:
        """Foreground and tracking of every camera; observations must be fitted in the
        order they were made."""
        t0 = time.perf_counter()
        for n in self.cameras.names:
            if n not in fs.images:
                raise ValueError(f"frame {fs.frame}: no image from camera {n}")
        names = list(self.cameras.names)
        fg = dict(zip(names, self._map(lambda n: self._foreground_one(n, fs.images[n]), names), strict=True))
        masks = {n: m for n, (m, _) in fg.items()}
        t1 = time.perf_counter()
        tracked = dict(zip(names, self._map(lambda n: self._track_one(n, fs.images[n], masks[n]), names), strict=True))
        t2 = time.perf_counter()
        return Observation(
            frame_set=fs,
            masks=masks,
            matching_masks={n: small for n, (_, small) in fg.items()},
            states={n: st for n, (st, _) in tracked.items()},
            started={n: off for n, (_, off) in tracked.items() if off is not None},
            timings_ms={"foreground": (t1 - t0) * 1e3, "tracking": (t2 - t1) * 1e3},
        )

    def _foreground_one(self, name: str, img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The camera's foreground mask and the same at the matching resolution (in the
        camera's thread, so that the fit finds it ready)."""
        bg = self.backgrounds[name]
        mask = bg.update(img)
        return mask, downscale_mask(mask, self.matching_size_wh[name], bg.box)

    def _track_one(self, name: str, img: np.ndarray, fg: np.ndarray) -> tuple[TrackState, np.ndarray | None]:
        """The camera's tracking result, and the offset from the points' mean to the
        silhouette's centre when tracking started on this frame (else None)."""
        tracker = self.trackers[name]
        state = tracker.update(img, fg)
        started = None
        if not state.active:
            comp, area = largest_component(fg)
            if area >= self.config.tracking.min_silhouette_px and tracker.start(img, comp):
                state = tracker.update(img, fg)  # zero motion: reports the seeded points
                if state.active and state.position_px is not None:
                    ys, xs = np.nonzero(comp)
                    started = np.array([xs.mean(), ys.mean()]) - state.position_px
        return state, started
