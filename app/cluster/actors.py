"""The two kinds of worker a show spread over machines is made of, as plain classes: Ray
makes them actors (app/cluster/runner.py), and tests can use them as they are.

- `CameraWorker`: one camera's capture, foreground and tracking (the per-camera half of a
  frame, estimator/observer.py), on the machine the camera is wired to: it reads the
  camera's recorded footage, or captures the live camera there (app/cluster/capture.py),
  or takes images sent. It publishes per frame a `CameraResult` (app/cluster/payload.py).
- `Fitter`: one performer's position and posture, smooth motion and joints (the fitting half,
  `Pipeline.fit` and `Pipeline.finish`), from the results of every camera. Its pipeline
  chooses the area she is in and hands her over between areas, as on one machine.

Both give the same numbers as `Pipeline.update` on one machine: a one-camera
`CameraObserver` does for its camera exactly what the whole set's observer does, and the fit
reads only the matching-resolution masks and the trackers' results.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from app.cluster.capture import WorkerCapture
from app.cluster.payload import CameraResult, camera_result, observation_of
from app.console.sources import VideoSource, size_mismatch
from estimator.body import Body
from estimator.camera import Camera, CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate, FrameSet
from estimator.observer import CameraObserver
from estimator.pipeline import Pipeline
from estimator.posture.index import SearchIndex


class FootageReader:
    """One camera's recorded footage read frame by frame, forward; asking for an earlier
    frame than the last (a looping show) opens it again."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path = Path(path)
        self.fps = fps
        self._source = VideoSource(self.path, fps)
        self._next = 0

    def frame(self, k: int) -> np.ndarray:
        """(H, W) uint8 grey, frame `k` (0-based) of the footage."""
        if k < self._next:
            self._source.rewind()
            self._next = 0
        while self._next < k:
            if not self._source.skip():
                raise ValueError(f"{self.path} ends at frame {self._next}, frame {k} was asked for")
            self._next += 1
        img = self._source.read()
        if img is None:
            raise ValueError(f"{self.path} ends at frame {self._next}, frame {k} was asked for")
        self._next += 1
        return img


class CameraWorker:
    """The per-camera half of every frame for one camera.

    Args:
        camera: the calibrated camera.
        config: the estimator's settings (silhouette, tracking, matching scale).
        background: (H, W) or (N, H, W) grey empty-stage images of this camera.
        footage: the camera's recorded footage, read here (the worker owns its capture);
            None: the caller sends each image.
    """

    def __init__(
        self,
        camera: Camera,
        config: EstimatorConfig,
        background: np.ndarray | Sequence[np.ndarray] | None,
        footage: Path | None = None,
        live: str | None = None,
        queue_size: int = 64,
    ) -> None:
        """`live`: the camera's device index or URL on this machine: the worker captures it
        (app/cluster/capture.py), and with no `background` it takes the first frames, with
        the stage empty, as the background (`background()` hands them over).
        `queue_size`: the frames of a live camera the console may still ask for."""
        self.name = camera.name
        self.capture = None if live is None else WorkerCapture(camera.name, live, camera.fps, queue_size)
        if background is None:
            if self.capture is None:
                raise ValueError(f"camera {camera.name}: no background, and no live camera to take one from")
            background = self.capture.background()
        self.empty_stage = np.asarray(background, dtype=np.uint8)
        empty = self.empty_stage
        wrong = size_mismatch(empty, camera.size_wh, "its live camera's images are" if live else "its background is")
        if wrong:
            raise ValueError(f"camera {camera.name}: {wrong}")
        self._empty = np.ascontiguousarray(empty if empty.ndim == 2 else empty[0])
        self.observer = CameraObserver(CameraSet((camera,), ()), config, {camera.name: background})
        self.reader = None if footage is None else FootageReader(footage, camera.fps)
        self.last_image: np.ndarray = self._empty  # the image observed last

    def observe(
        self, frame: int, t: float, image: np.ndarray | None = None, capture: tuple[int, int] | None = None
    ) -> CameraResult | None:
        """Foreground and tracking of frame `frame` (captured at `t` seconds): of `image`,
        else of the live camera's frame `capture` ((worker number, index): None where that
        frame is gone), else of the footage's frame `frame`. Frames must come in the order
        they were captured."""
        t0 = time.perf_counter()
        if image is None and capture is not None:
            if self.capture is None:
                raise ValueError(f"camera {self.name}: frame {capture} asked for, and no live camera here")
            image = self.capture.frame(capture[1])
            if image is None:
                return None
        elif image is None:
            if self.reader is None:
                raise ValueError(f"camera {self.name}: no footage to read frame {frame} from, and no image sent")
            image = self.reader.frame(frame)
        capture_ms = (time.perf_counter() - t0) * 1e3
        self.last_image = image
        obs = self.observer.observe(FrameSet(frame, t, {self.name: image}))
        return camera_result(obs, self.name, time.time(), capture_ms)

    def reset(self) -> None:
        """A new performance: background models and trackers start again."""
        self.observer.reset()

    def warm_up(self) -> int:
        """Observe the empty stage once and start again, so that the first frame set of the
        show does not wait on first-call costs (lazy imports, compiled kernels from the
        cache); returns the process id."""
        self.observer.observe(FrameSet(-1, 0.0, {self.name: self._empty}))
        self.reset()
        return os.getpid()

    def pid(self) -> int:
        """The worker's process id (the fault drills kill it)."""
        return os.getpid()

    def close(self) -> None:
        """Let the live camera go (another process may open it then)."""
        if self.capture is not None:
            self.capture.stop()


class Fitter:
    """Position, posture, smooth motion and joints of one performer, from the cameras'
    results (arguments as `Pipeline`'s; the backgrounds only check the camera set)."""

    def __init__(
        self,
        body: Body,
        dictionary: PostureDictionary,
        cameras: CameraSet,
        config: EstimatorConfig,
        backgrounds: Mapping[str, np.ndarray | Sequence[np.ndarray]],
        index: SearchIndex | None = None,
    ) -> None:
        self.pipeline = Pipeline(body, dictionary, cameras, config, backgrounds, index=index)

    def fit(self, frame: int, t: float, results: Sequence[CameraResult], posture_every: int | None = None) -> Estimate:
        """The estimate of frame set `frame` from the results that arrived (a camera missing
        from `results` is left out of this frame's fit). `posture_every`: the posture
        interval from now on (a live show lowers the rate when the fit falls behind)."""
        if posture_every is not None:
            self.pipeline.posture_every = posture_every
        return self.pipeline.finish(self.pipeline.fit(observation_of(frame, t, results)))

    def reset(self) -> None:
        self.pipeline.reset()

    def pid(self) -> int:
        return os.getpid()
