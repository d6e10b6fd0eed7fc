"""`vfs estimate`: run the pipeline over recorded footage, write estimates (JSON Lines) and
optionally the smoothed motion as BVH."""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numba
import numpy as np

from app.observing import ObservingProcess, observed_elsewhere
from app.video import grey, open_video
from estimator.body import Body
from estimator.bvh import motion_from_rotations, write_bvh
from estimator.camera import CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate, FrameSet
from estimator.pipeline import Pipeline
from estimator.skeleton import matrix_from_quat_wxyz

log = logging.getLogger(__name__)


def read_frames(path: Path, limit: int | None = None) -> list[np.ndarray]:
    cap = open_video(path)
    if not cap.isOpened():
        raise ValueError(f"cannot open video {path} (is it a video OpenCV can read?)")
    out: list[np.ndarray] = []
    while limit is None or len(out) < limit:
        ok, img = cap.read()
        if not ok:
            break
        out.append(grey(img))
    cap.release()
    if not out:
        raise ValueError(f"video {path} holds no frames")
    return out


def frame_sets(videos: dict[str, Path], fps: float) -> Iterator[FrameSet]:
    """Frame sets of synchronised videos (one per camera), stopping at the shortest."""
    caps = {n: open_video(p) for n, p in videos.items()}
    for n, c in caps.items():
        if not c.isOpened():
            raise ValueError(f"cannot open video {videos[n]} for camera {n}")
    try:
        f = 0
        while True:
            imgs = {}
            for n, c in caps.items():
                ok, img = c.read()
                if not ok:
                    return
                imgs[n] = grey(img)
            yield FrameSet(f, f / fps, imgs)
            f += 1
    finally:
        for c in caps.values():
            c.release()


def video_frame_count(path: Path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    return n


def estimate_record(e: Estimate, names: tuple[str, ...]) -> dict[str, Any]:
    """An estimate in the JSON Lines schema of DESIGN.md."""

    def vec(v: np.ndarray | None, nd: int = 5) -> list[float] | None:
        return None if v is None else [round(float(x), nd) for x in v]

    def per_joint(a: np.ndarray | None, nd: int) -> dict[str, list[float] | None] | None:
        return None if a is None else {n: vec(a[j], nd) for j, n in enumerate(names)}

    smoothed_pos = None
    if e.position is not None and e.smoothed_joints is not None:
        smoothed_pos = vec(e.smoothed_joints[0])
    return {
        "frame": e.frame,
        "t": round(e.t, 6),
        "position": vec(e.joints[0]) if e.joints is not None else vec(e.position),
        "position_h": vec(e.position),
        "posture_index": e.posture_index,
        "posture_estimated": e.posture_estimated,
        "score": None if e.score is None else round(e.score, 5),
        "camera_scores": {k: round(v, 5) for k, v in e.camera_scores.items()},
        "area": e.area,
        "joints": per_joint(e.joints, 5),
        "rotations": per_joint(e.rotations, 6),
        "smoothed": {
            "position": smoothed_pos,
            "playhead": None if e.playhead is None else round(e.playhead, 3),
            "joints": per_joint(e.smoothed_joints, 5),
            "rotations": per_joint(e.smoothed_rotations, 6),
        },
        "timings_ms": {k: round(v, 3) for k, v in e.timings_ms.items()},
    }


class _FirstFree:
    """A call that runs once, on whichever thread asks for it first (`run`); `result`
    runs it if nobody has, else waits for it."""

    def __init__(self, fn: Callable[[Any], Estimate], arg: Any) -> None:
        self._fn, self._arg = fn, arg
        self._lock = threading.Lock()
        self._claimed = False
        self._done = threading.Event()
        self._value: Estimate | None = None
        self._error: BaseException | None = None

    def run(self) -> None:
        with self._lock:
            if self._claimed:
                return
            self._claimed = True
        try:
            self._value = self._fn(self._arg)
        except BaseException as e:  # handed to the thread that asks for the result
            self._error = e
        finally:
            self._done.set()

    def result(self) -> Estimate:
        self.run()
        self._done.wait()
        if self._error is not None:
            raise self._error
        assert self._value is not None
        return self._value


def pipelined(pipe: Pipeline, frame_sets: Iterable[FrameSet], observer: ThreadPoolExecutor) -> Iterator[Estimate]:
    """The estimates of `frame_sets`, in order, the same as `pipe.update` of each.

    The calling thread fits (position, posture search) frame t while `observer` (one
    worker) observes frame t+1 (foreground, tracking); OpenCV and the compiled kernels
    release the GIL, so the two halves share the cores instead of taking turns. Frame
    t-1 is finished (smooth motion, joints) by whichever of the two is done with its half
    first, so that the shorter half takes it whichever that is (posture on every frame or
    not, a heavy frame or a light one). An estimate is yielded once the next frame is
    fitted (one frame of latency)."""
    it = iter(frame_sets)
    first = next(it, None)
    if first is None:
        return
    observed: Future[Any] = observer.submit(pipe.observe, first)
    finishing: _FirstFree | None = None
    for fs in it:
        obs = observed.result()
        last = finishing

        def observe_then_finish(frame_set: FrameSet = fs, pending: _FirstFree | None = last) -> Any:
            out = pipe.observe(frame_set)
            if pending is not None:
                pending.run()
            return out

        observed = observer.submit(observe_then_finish)
        fit = pipe.fit(obs)
        if last is not None:
            yield last.result()
        finishing = _FirstFree(pipe.finish, fit)
    fit = pipe.fit(observed.result())
    if finishing is not None:
        yield finishing.result()
    yield pipe.finish(fit)


#: How the per-camera half of each frame runs beside the fitting half: "inline" (one
#: `update` after the other), "thread" (`pipelined`) or "process" (`app.observing`).
ObserveMode = Literal["inline", "thread", "process"]


@dataclass(frozen=True)
class ThreadPlan:
    """How `run_estimation` uses the cores: threads for the cameras' foreground and
    tracking, numba threads of the fitting thread, and where the per-camera half of the
    frames after the one being fitted runs (`ObserveMode`)."""

    camera_threads: int
    numba_threads: int
    observe: ObserveMode

    @property
    def pipelined(self) -> bool:
        return self.observe != "inline"


def thread_plan(cpus: int, cameras: int, observe: ObserveMode | None = None) -> ThreadPlan:
    """The plan for a machine with `cpus` cores (`make bench` row d measures the plans of
    two cores against each other); `observe` forces where the per-camera half runs.

    With two cores or more, a second process observes the frame sets ahead while this one
    fits and finishes: in a thread of this process instead, the two halves' Python takes
    turns at the GIL, and on two cores row d puts the process ahead of the thread and of
    one frame after the other, with posture on every frame and on every 4th. On two cores
    each half gets one (the cameras one after the other, numba on one thread); with more,
    the cameras get threads of their own in the observing process and numba the cores
    left over (measured on two cores only). One core: one frame after the other."""
    cpus = max(cpus, 1)
    if observe is None:
        observe = "inline" if cpus == 1 else "process"
    if observe == "inline":
        return ThreadPlan(min(cameras, cpus), cpus, "inline")
    if cpus <= 2:
        return ThreadPlan(1, 1, observe)
    return ThreadPlan(min(cameras, cpus - 1), cpus - 1, observe)


@contextmanager
def numba_threads(n: int) -> Iterator[None]:
    """numba's parallel loops called from this thread use at most `n` threads inside the
    block (numba's setting is the calling thread's own)."""
    before = numba.get_num_threads()
    numba.set_num_threads(max(1, min(n, before)))
    try:
        yield
    finally:
        numba.set_num_threads(before)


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
) -> dict[str, float]:
    """Run the pipeline over the videos; returns frames, seconds (wall, decoding and set-up
    included), decoding_seconds (reading the videos, on this thread) and the fps the
    pipeline achieved (wall time less decoding and `on_estimate`).
    `observe` forces where the per-camera half runs (default: `thread_plan`'s choice)."""
    fps_in = cameras.cameras[0].fps
    n = 0
    outside = 0.0
    t0 = time.perf_counter()
    decoded = _Timed(frame_sets(videos, fps_in))
    # As `thread_plan` says: a second process (or a thread) that observes the frame sets
    # ahead while this one fits, or one frame after the other with the cameras on
    # threads of their own.
    plan = thread_plan(os.cpu_count() or 1, len(cameras.cameras), observe)
    with (
        numba_threads(plan.numba_threads),
        ThreadPoolExecutor(max_workers=plan.camera_threads, thread_name_prefix="camera") as pool,
        ThreadPoolExecutor(max_workers=1, thread_name_prefix="observe") as observer,
        ExitStack() as stack,
    ):
        in_thread = plan.observe != "process" and plan.camera_threads > 1
        pipe = Pipeline(body, dictionary, cameras, config, backgrounds, pool.map if in_thread else map)
        estimates: Iterable[Estimate]
        if plan.observe == "process":
            observing = stack.enter_context(
                ObservingProcess(cameras, config, backgrounds, camera_threads=plan.camera_threads)
            )
            estimates = observed_elsewhere(pipe, decoded, observing)
        elif plan.observe == "thread":
            estimates = pipelined(pipe, decoded, observer)
        else:
            estimates = map(pipe.update, decoded)
        start = time.perf_counter()
        for est in estimates:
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
