"""`vfs estimate`: run the pipeline over recorded footage, write estimates (JSON Lines) and
optionally the smoothed motion as BVH."""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from app.schedule import ObserveMode, planned_pipeline, thread_plan
from app.video import frame_sets
from estimator.body import Body
from estimator.bvh import motion_from_rotations, write_bvh
from estimator.camera import CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate, FrameSet
from estimator.posture.index import SearchIndex
from estimator.skeleton import matrix_from_quat_wxyz

log = logging.getLogger(__name__)


class _Timed:
    """An iterator that adds the seconds spent in it to `seconds` (frame decoding)."""

    def __init__(self, it: Iterator[FrameSet]) -> None:
        self.it = it
        self.seconds = 0.0

    def __iter__(self) -> _Timed:
        return self

    def __next__(self) -> FrameSet:
        a = time.perf_counter()
        try:
            return next(self.it)
        finally:
            self.seconds += time.perf_counter() - a


def run_estimation(
    body: Body,
    dictionary: PostureDictionary,
    cameras: CameraSet,
    config: EstimatorConfig,
    videos: dict[str, Path],
    backgrounds: dict[str, list[np.ndarray]],
    on_estimate: Callable[[Estimate], None],
    progress: Callable[[int], None] | None = None,
    observe: ObserveMode | None = None,
    index: SearchIndex | None = None,
) -> dict[str, float]:
    """Run the pipeline over the videos; returns frames, seconds (wall, decoding and set-up
    included), decoding_seconds (reading the videos, on this thread) and the fps the
    pipeline achieved (wall time less decoding and `on_estimate`).
    `observe` forces where the per-camera half runs (default: `thread_plan`'s choice);
    `index`: the search index of body and dictionary (default: built here)."""
    fps_in = cameras.cameras[0].fps
    n = 0
    outside = 0.0
    t0 = time.perf_counter()
    decoded = _Timed(frame_sets(videos, fps_in))
    # As `thread_plan` says: a second process (or a thread) that observes the frame sets
    # ahead while this one fits, or one frame after the other with the cameras on
    # threads of their own.
    plan = thread_plan(os.cpu_count() or 1, len(cameras.cameras), observe)
    with planned_pipeline(body, dictionary, cameras, config, backgrounds, plan, index) as run:
        start = time.perf_counter()
        for est in run.estimates(decoded):
            a = time.perf_counter()
            on_estimate(est)
            n += 1
            if progress is not None:
                progress(n)
            outside += time.perf_counter() - a
        busy = time.perf_counter() - start - outside - decoded.seconds
    wall = time.perf_counter() - t0
    return {
        "frames": n,
        "seconds": wall,
        "decoding_seconds": decoded.seconds,
        "pipeline_seconds": busy,
        "fps": n / busy if busy > 0 else 0.0,
    }


def write_smoothed_bvh(body: Body, estimates: list[Estimate], frame_time: float, path: Path) -> int:
    """The smoothed motion (and the estimated position) as BVH in metres; returns frames."""
    rows = [e for e in estimates if e.smoothed_rotations is not None and e.smoothed_joints is not None]
    if not rows:
        raise ValueError("no estimated frames to write as BVH (the performer was never found)")
    R = matrix_from_quat_wxyz(np.stack([e.smoothed_rotations for e in rows]))  # type: ignore[misc]
    root = np.stack([e.smoothed_joints[0] for e in rows])  # type: ignore[index]
    write_bvh(motion_from_rotations(body.skeleton, R, root, frame_time), path)
    return len(rows)
