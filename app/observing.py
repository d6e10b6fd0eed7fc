"""Observing in another process: the per-camera half of every frame (foreground,
tracking; `estimator.observer.CameraObserver`) runs in a child process while this one
fits and finishes the frames before it.

Why a process and not a thread: both halves run Python between their compiled and OpenCV
calls, and two threads take turns at the GIL for it; beside each other each half runs
slower than alone (`make bench`, row d, which also runs both plans against
each other). In its own process the observing half has its own interpreter.

How the frames travel: through shared memory, a ring of `slots` frame sets. Each slot
holds every camera's image, written here, and the foreground at full and at matching
resolution, written by the child; a pipe says which frame is in which slot and brings the
trackers' results back. An observation's masks are views of its slot: they stay valid
until the frame set `slots` frames later is observed (`observed_elsewhere` submits at most
`slots - 1` frame sets ahead of the one it fits, so it never waits on them).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import shutil
import threading
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import suppress
from dataclasses import dataclass
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np

from app.heap import freeze_long_lived
from estimator.camera import CameraSet
from estimator.config import EstimatorConfig
from estimator.frames import Estimate, FrameSet, Observation
from estimator.observer import CameraObserver, matching_size_wh
from estimator.pipeline import Pipeline

#: Frame sets in the shared memory: up to 7 observed ahead of the one being fitted.
DEFAULT_SLOTS = 8

#: Seconds to wait for the child to start (imports, compiled kernels from numba's cache).
START_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class _Layout:
    """Where each camera's arrays lie in one slot of the shared memory (byte offsets)."""

    names: tuple[str, ...]
    image_hw: tuple[tuple[int, int], ...]
    matching_hw: tuple[tuple[int, int], ...]
    slot_bytes: int

    @staticmethod
    def of(cameras: CameraSet, config: EstimatorConfig) -> _Layout:
        s = config.search.matching_scale
        image = tuple((c.size_wh[1], c.size_wh[0]) for c in cameras.cameras)
        small = tuple(matching_size_wh(c, s)[::-1] for c in cameras.cameras)
        # image (uint8) + mask (bool) + matching mask (bool), 64-byte aligned per slot.
        size = sum(2 * h * w + hs * ws for (h, w), (hs, ws) in zip(image, small, strict=True))
        return _Layout(tuple(cameras.names), image, small, (size + 63) // 64 * 64)

    def views(self, buf: Any, slots: int) -> list[dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]]:
        """Per slot: camera name -> (image uint8, mask bool, matching mask bool) views."""
        out = []
        for k in range(slots):
            at = k * self.slot_bytes
            cams = {}
            for n, (h, w), (hs, ws) in zip(self.names, self.image_hw, self.matching_hw, strict=True):
                img = np.ndarray((h, w), np.uint8, buf, at)
                mask = np.ndarray((h, w), np.bool_, buf, at + h * w)
                small = np.ndarray((hs, ws), np.bool_, buf, at + 2 * h * w)
                at += 2 * h * w + hs * ws
                cams[n] = (img, mask, small)
            out.append(cams)
        return out


def _serve(
    conn: Connection,
    shm_name: str,
    slots: int,
    cameras: CameraSet,
    config: EstimatorConfig,
    backgrounds: Mapping[str, np.ndarray | Sequence[np.ndarray]],
    camera_threads: int,
) -> None:
    """The child: observe the frame set of each slot it is told of, in order."""
    # OpenCV's own pool off, as in the parent (`app.schedule.opencv_pool_off`): the cameras
    # get threads of their own here where the plan gives them any, and on two cores the
    # other core is the fit's. Its spinning workers took CPU from the fitting process.
    cv2.setNumThreads(1)
    shm = shared_memory.SharedMemory(name=shm_name)
    pool = ThreadPoolExecutor(camera_threads, thread_name_prefix="camera") if camera_threads > 1 else None
    views = []
    try:
        try:
            observer = CameraObserver(cameras, config, backgrounds, pool.map if pool is not None else map)
        except Exception as e:  # e.g. empty-stage frames that do not fit the cameras
            e.add_note("(in the observing process, setting up)")
            conn.send(("error", None, e))
            return
        views = _Layout.of(cameras, config).views(shm.buf, slots)
        freeze_long_lived()  # this process's set-up lives as long as it: no full collection walks it
        conn.send(("ready",))
        while (msg := conn.recv()) is not None:
            if msg[0] == "reset":
                observer.reset()
                continue
            _, slot, frame, t = msg
            try:
                # No copies: a tracker keeps frame k's image until it has observed frame
                # k + 1, and the parent writes frame k's slot again (with frame k +
                # slots) only after it has taken that observation (`submit`).
                images = {n: v[0] for n, v in views[slot].items()}
                obs = observer.observe(FrameSet(frame, t, images))
                for n, (_, mask, small) in views[slot].items():
                    mask[...] = obs.masks[n]
                    small[...] = obs.matching_masks[n]
                conn.send(("observed", frame, obs.states, obs.started, obs.timings_ms))
            except Exception as e:  # handed to the parent, which raises it
                e.add_note(f"(in the observing process, frame {frame})")
                try:
                    conn.send(("error", frame, e))
                except Exception:  # an error that does not pickle: its text
                    conn.send(("error", frame, RuntimeError("".join(traceback.format_exception(e)))))
    except (EOFError, KeyboardInterrupt):
        pass  # the parent went away
    finally:
        if pool is not None:
            pool.shutdown()
        views = []
        with suppress(BufferError):  # an error's traceback may still hold a view
            shm.close()


def check_shared_memory(size: int, folder: str = "/dev/shm") -> None:
    """A clear error where the shared memory would not hold `size` bytes (a container's
    /dev/shm is 64 MB unless it is given more): past its end, writing would kill this
    process (SIGBUS) instead of raising."""
    if not os.path.isdir(folder):
        return  # not Linux's tmpfs: the system reports its own errors
    free = shutil.disk_usage(folder).free
    if free < size:
        raise RuntimeError(
            f"the observing process needs {size / 2**20:.0f} MB of shared memory, {folder} has "
            f"{free / 2**20:.0f} MB free: give the container more (`docker run --shm-size=256m`) "
            "or observe in a thread (`vfs estimate --observe thread`)"
        )


class ObservingProcess:
    """A child process that observes frame sets for this one (`CameraObserver` there).

    `submit(fs)` frame sets in order, `result()` their observations in the same order;
    `reset()` starts over (as `Pipeline.reset` does). Close it (or use `with`) to stop
    the child and free the shared memory.

    Args:
        cameras, config, backgrounds: as for `Pipeline`.
        slots: frame sets the shared memory holds; at most `slots - 1` may wait to be
            taken, and an observation's masks stay valid until the frame set `slots`
            later is observed. More than the next one let each process run on where
            the halves' costs change from frame to frame.
        camera_threads: threads for the cameras inside the child (1: one after the other).
    """

    def __init__(
        self,
        cameras: CameraSet,
        config: EstimatorConfig,
        backgrounds: Mapping[str, np.ndarray | Sequence[np.ndarray]],
        slots: int = DEFAULT_SLOTS,
        camera_threads: int = 1,
    ) -> None:
        if slots < 2:
            raise ValueError(f"ObservingProcess needs at least 2 slots, got {slots}")
        missing = [c for c in cameras.names if c not in backgrounds]
        if missing:
            raise ValueError(f"no background images for cameras {missing}")
        self.cameras = cameras
        self.slots = slots
        self._layout = _Layout.of(cameras, config)
        size = self._layout.slot_bytes * slots
        check_shared_memory(size)
        self._shm = shared_memory.SharedMemory(create=True, size=size)
        self._views = self._layout.views(self._shm.buf, slots)
        ctx = mp.get_context("spawn")  # not fork: this process has threads (numba, OpenCV)
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve,
            args=(child, self._shm.name, slots, cameras, config, dict(backgrounds), camera_threads),
            name="vfs-observe",
            daemon=True,
        )
        self._closed = False
        try:
            self._proc.start()
            child.close()
            if not self._conn.poll(START_TIMEOUT_S):
                raise RuntimeError(f"the observing process did not start within {START_TIMEOUT_S:.0f} s")
            self._receive()
        except BaseException:
            self.close()
            raise
        self._sent: deque[FrameSet] = deque()
        self._submitted = 0
        self._taken = 0

    @property
    def pid(self) -> int | None:
        """The child's process id (None before it started)."""
        return self._proc.pid

    @property
    def alive(self) -> bool:
        """Whether the child runs."""
        return self._proc.is_alive()

    def _ended(self, cause: BaseException) -> RuntimeError:
        self._proc.join(1.0)
        err = RuntimeError(
            f"the observing process ended unexpectedly (exit code {self._proc.exitcode}); "
            "run with the per-camera half in this process (`vfs estimate --observe thread`) to see its error here"
        )
        err.__cause__ = cause
        return err

    def _send(self, msg: tuple[Any, ...]) -> None:
        try:
            self._conn.send(msg)
        except OSError as e:
            raise self._ended(e) from e

    def _receive(self) -> tuple[Any, ...]:
        try:
            msg: tuple[Any, ...] = self._conn.recv()
        except (EOFError, OSError) as e:
            raise self._ended(e) from e
        if msg[0] == "error":
            raise msg[2]
        return msg

    def reset(self) -> None:
        """Start over: the child's background models and trackers are reset (any
        observation not yet taken is dropped)."""
        while self._sent:
            self.result()
        self._send(("reset",))

    def submit(self, fs: FrameSet) -> None:
        """Hand a frame set to the child (its images are copied into the next slot)."""
        if len(self._sent) >= self.slots - 1:
            raise RuntimeError(
                f"ObservingProcess: {len(self._sent)} frame sets already submitted and not taken; "
                f"at most {self.slots - 1} fit in its {self.slots} slots"
            )
        slot = self._submitted % self.slots
        for n, (h, w) in zip(self._layout.names, self._layout.image_hw, strict=True):
            img = fs.images.get(n)
            if img is None:
                raise ValueError(f"frame {fs.frame}: no image from camera {n}")
            if img.shape != (h, w):
                raise ValueError(
                    f"frame {fs.frame}, camera {n}: image is {img.shape[1]}x{img.shape[0]}, "
                    f"the camera file says {w}x{h}"
                )
            self._views[slot][n][0][...] = img
        self._send(("frame", slot, fs.frame, fs.t))
        self._sent.append(fs)
        self._submitted += 1

    def result(self) -> Observation:
        """The observation of the oldest frame set submitted and not yet taken."""
        if not self._sent:
            raise RuntimeError("ObservingProcess.result: nothing was submitted")
        # Its own count, not `_submitted - len(_sent)`: a feeding thread may submit while
        # this one takes (`observed_elsewhere` with a live feed).
        slot = self._taken % self.slots
        fs = self._sent.popleft()
        self._taken += 1
        _, frame, states, started, timings = self._receive()
        assert frame == fs.frame, (frame, fs.frame)
        views = self._views[slot]
        return Observation(
            frame_set=fs,
            masks={n: v[1] for n, v in views.items()},
            matching_masks={n: v[2] for n, v in views.items()},
            states=states,
            started=started,
            timings_ms=timings,
        )

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._proc.is_alive():
            with suppress(OSError):  # it may be ending by itself
                self._conn.send(None)
            self._proc.join(10.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(5.0)
        self._conn.close()
        self._views = []
        self._shm.unlink()
        with suppress(BufferError):  # observations still refer to it: the mapping goes when they do
            self._shm.close()

    def __enter__(self) -> ObservingProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@runtime_checkable
class LiveFrameSets(Protocol):
    """Frame sets that arrive as the cameras capture them (a live show's feed): iterating
    waits for the next one, and a thread of their own hands them to the observing process
    (`observed_as_they_arrive`). `live` (true) is what tells such a feed from a list."""

    live: bool

    def __iter__(self) -> Iterator[FrameSet]: ...


def observed_elsewhere(
    pipe: Pipeline,
    frame_sets: Iterable[FrameSet],
    observing: ObservingProcess,
    ahead: int | Callable[[], int] | None = None,
) -> Iterator[Estimate]:
    """The estimates of `frame_sets`, in order, the same as `pipe.update` of each after
    `pipe.reset()`, with the observing half in `observing`'s process: this process fits
    and finishes frame t while the child observes the frame sets after it (`ahead` of them,
    at most its slots - 1, the default; a callable is asked again as each set is handed
    over, so a live show can change it as it goes). Both start over (`reset`): the child's
    per-camera state and the pipeline's own are two copies that must begin together.

    From a live feed (`LiveFrameSets`) a thread of this process hands each set to the child
    as soon as it has arrived and there is room (`observed_as_they_arrive`): the cameras'
    half works on while a long posture frame is fitted, and frame t is fitted as soon as it
    is observed, never held until frame t + 1 has arrived. From any other source a set is
    taken only when there is room for it, in this thread."""
    pipe.reset()
    observing.reset()
    most = observing.slots - 1

    def room() -> int:
        wanted = most if ahead is None else ahead() if callable(ahead) else ahead
        return max(1, min(int(wanted), most))

    if isinstance(frame_sets, LiveFrameSets):
        yield from observed_as_they_arrive(pipe, frame_sets, observing, room)
        return
    frames = iter(frame_sets)
    waiting = 0
    ended = False

    def fill() -> None:
        nonlocal waiting, ended
        while not ended and waiting < room():
            nxt = next(frames, None)
            if nxt is None:
                ended = True
                return
            observing.submit(nxt)
            waiting += 1

    fill()
    while waiting:
        obs = observing.result()
        waiting -= 1
        fill()
        yield pipe.finish(pipe.fit(obs))
        fill()


#: What the feeding thread hands over after the feed's last frame set.
_END = object()

#: How long the feeding thread may take to notice that its estimates are no longer
#: wanted (the feed's own wait for a frame set is shorter: `TakeFeed`, 0.5 s).
FEEDER_JOIN_S = 5.0


def observed_as_they_arrive(
    pipe: Pipeline, frame_sets: LiveFrameSets, observing: ObservingProcess, room: Callable[[], int]
) -> Iterator[Estimate]:
    """The estimates of a live feed, in order (`observed_elsewhere` after its resets): a
    feeding thread takes each frame set from the feed as soon as fewer than `room()` wait
    to be fitted after the one being fitted, and submits it to the child; this thread
    takes the observations in order and fits them.

    Why a thread: handed over only between fits, the sets that arrive during a long posture
    frame waited for its end, and then for the child one after the other, while the child
    had sat idle; with four cameras the cameras' half is most of a frame period, so that
    wait was never made up and the show skipped frame sets. An observation's masks stay
    valid as for `observed_elsewhere`: set t's slot is written again by set t + slots,
    which the feeder submits only once set t + 1 is taken, after set t's estimate has been
    handed out and this generator resumed."""
    cond = threading.Condition()
    handed: queue.SimpleQueue[object] = queue.SimpleQueue()  # per set submitted: True; then _END or the error
    stop = threading.Event()
    ahead = 0  # submitted and not yet taken to be fitted (under cond)

    def feed() -> None:
        nonlocal ahead
        try:
            frames = iter(frame_sets)
            while True:
                with cond:
                    while ahead >= room() and not stop.is_set():
                        cond.wait(0.05)  # room() may grow meanwhile
                if stop.is_set():
                    return
                fs = next(frames, None)  # waits for the cameras; the feed applies its latency rule
                if fs is None:
                    handed.put(_END)
                    return
                if stop.is_set():
                    return
                observing.submit(fs)
                with cond:
                    ahead += 1
                handed.put(True)
        except BaseException as e:  # handed to the fitting thread, which raises it
            handed.put(e)

    feeder = threading.Thread(target=feed, name="observe-feed", daemon=True)
    feeder.start()
    try:
        while (got := handed.get()) is not _END:
            if isinstance(got, BaseException):
                raise got
            obs = observing.result()
            with cond:
                ahead -= 1
                cond.notify()
            yield pipe.finish(pipe.fit(obs))
    finally:
        stop.set()
        with cond:
            cond.notify()
        feeder.join(FEEDER_JOIN_S)
