"""Frame sources for a live show: recorded footage or live cameras, one capture thread each.

A `FrameSource` yields grey images of one camera. `CaptureThread` reads it (paced at the
footage's fps for recordings; as fast as the device delivers for live cameras), stamps each
image with its capture time (seconds, `time.time()` clock, so it compares across processes on
one machine) and puts it into a bounded queue; when the queue is full the oldest frame is
dropped and counted, so a slow pipeline loses frames instead of gathering latency.
`FrameSetAssembler` pairs the cameras' frames by timestamp into `FrameSet`s.
"""

from __future__ import annotations

import collections
import logging
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from app.video import VIDEO_SUFFIXES, grey, open_video
from estimator.frames import FrameSet

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")
#: Empty-stage frames a camera's background model starts from.
BACKGROUND_FRAMES = 30


class SourceError(ValueError):
    """A frame source that cannot be opened or read; the message says what to fix."""


class FrameSource(Protocol):
    """One camera's images. `read()` returns (H, W) uint8 grey, or None at the end."""

    fps: float
    live: bool  # live cameras are not paced: they deliver at their own rate

    def read(self) -> np.ndarray | None: ...

    def skip(self) -> bool:
        """Pass over one frame without decoding it fully; False at the end."""
        ...

    def rewind(self) -> None: ...

    def close(self) -> None: ...


class _CaptureSource:
    """Frames from an OpenCV VideoCapture (`self._cap`, opened by the subclass)."""

    live: bool
    fps: float
    _cap: cv2.VideoCapture

    def read(self) -> np.ndarray | None:
        ok, img = self._cap.read()
        return grey(img) if ok else None

    def skip(self) -> bool:
        return bool(self._cap.grab())

    def rewind(self) -> None:
        pass

    def close(self) -> None:
        self._cap.release()


class VideoSource(_CaptureSource):
    """A video file (any format OpenCV's FFmpeg backend reads), at `fps` or its own rate."""

    live = False

    def __init__(self, path: Path, fps: float | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise SourceError(f"video {self.path} does not exist")
        self._cap = open_video(self.path)
        if not self._cap.isOpened():
            raise SourceError(f"cannot open video {self.path}: is it a video OpenCV can read?")
        own = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = float(fps or own or 0.0)
        if self.fps <= 0:
            raise SourceError(f"video {self.path} gives no frame rate; set the camera's fps in the camera set")

    def rewind(self) -> None:
        self._cap.release()
        self._cap = open_video(self.path)


class _IndexedSource:
    """Frames by index over a list (files or decoded images); subclasses say how to get one."""

    live = False
    fps: float

    def __init__(self) -> None:
        self._i = 0

    def _count(self) -> int:
        raise NotImplementedError

    def _frame(self, i: int) -> np.ndarray:
        raise NotImplementedError

    def read(self) -> np.ndarray | None:
        if self._i >= self._count():
            return None
        self._i += 1
        return self._frame(self._i - 1)

    def skip(self) -> bool:
        self._i += 1
        return self._i <= self._count()

    def rewind(self) -> None:
        self._i = 0

    def close(self) -> None:
        pass


class ImageFolderSource(_IndexedSource):
    """A folder of numbered images (sorted by name), played at `fps`."""

    def __init__(self, folder: Path, fps: float) -> None:
        super().__init__()
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise SourceError(f"image folder {self.folder} does not exist")
        self._files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._files:
            raise SourceError(f"image folder {self.folder} holds no images ({', '.join(IMAGE_SUFFIXES)})")
        if fps <= 0:
            raise SourceError(f"image folder {self.folder}: fps must be positive, got {fps}")
        self.fps = float(fps)

    def _count(self) -> int:
        return len(self._files)

    def _frame(self, i: int) -> np.ndarray:
        img = cv2.imread(str(self._files[i]), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise SourceError(f"cannot read image {self._files[i]}")
        return img


#: How long a live stream may take to open or to give a frame.
OPEN_TIMEOUT_MS = 5000


class LiveSource(_CaptureSource):
    """A live camera: an OpenCV device index ("0") or a stream URL (rtsp://, http://, a file)."""

    live = True

    def __init__(self, spec: str, fps: float) -> None:
        self.spec = spec
        if spec.isdigit():
            self._cap = cv2.VideoCapture(int(spec))
        else:  # a stream that does not answer fails in seconds, not in FFmpeg's default half minute
            timeouts = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, OPEN_TIMEOUT_MS]
            timeouts += [cv2.CAP_PROP_READ_TIMEOUT_MSEC, OPEN_TIMEOUT_MS]
            self._cap = cv2.VideoCapture(spec, cv2.CAP_ANY, timeouts)
        if not self._cap.isOpened():
            raise SourceError(
                f"cannot open live camera {spec!r}: check the device index or URL and that it is reachable"
            )
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS) or fps)


class PreloadedSource(_IndexedSource):
    """Another recorded source decoded into memory once (`load`), then played from there:
    looping footage costs no decoding (decoding FFV1 at 640x480 costs milliseconds a frame, more
    than a 2-core machine can spare at 100 fps beside the estimator). With `cache`, a file
    that keeps the decoded frames (one .npy per footage, named by its path, size and time):
    the next show of the same footage maps it instead of decoding again, which took most of
    a warm start's seconds."""

    MAX_BYTES = 4 * 2**30
    #: The kept decoded footage, all files together: the oldest go first beyond it.
    CACHE_BYTES = 8 * 2**30

    def __init__(self, inner: FrameSource, what: str, cache: Path | None = None) -> None:
        super().__init__()
        self.inner = inner
        self.what = what
        self.fps = inner.fps
        self.cache = cache
        self._frames: list[np.ndarray] | np.ndarray = []

    def load(self) -> None:
        if self.cache is not None and self.cache.is_file():
            try:
                self._frames = np.load(self.cache, mmap_mode="r")
                os.utime(self.cache)  # used now: the last to go when the folder is pruned
                self.inner.close()
                return
            except (OSError, ValueError) as exc:  # unreadable or cut short: decode again
                log.warning("%s: decoded frames in %s unusable (%s); decoding again", self.what, self.cache, exc)
        frames: list[np.ndarray] = []
        size = 0
        while (img := self.inner.read()) is not None:
            frames.append(img)
            size += img.nbytes
            if size > self.MAX_BYTES:
                raise SourceError(
                    f"{self.what}: more than {self.MAX_BYTES // 2**30} GB decoded; play it without preload"
                )
        self.inner.close()
        if not frames:
            raise SourceError(f"{self.what} holds no frames")
        self._frames = frames
        if self.cache is not None:
            self._keep(frames, self.cache)

    def _keep(self, frames: list[np.ndarray], path: Path) -> None:
        """Write the decoded frames for the next show (a failure costs only the next decode)."""
        tmp = path.with_name(path.name + ".part")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=(len(frames), *frames[0].shape))
            for i, img in enumerate(frames):
                out[i] = img
            out.flush()
            del out
            tmp.replace(path)
            kept = sorted(path.parent.glob("*.npy"), key=lambda p: p.stat().st_mtime, reverse=True)
            total = 0
            for f in kept:
                total += f.stat().st_size
                if total > self.CACHE_BYTES and f != path:
                    f.unlink(missing_ok=True)
        except (OSError, ValueError) as exc:
            log.warning("%s: could not keep the decoded frames in %s: %s", self.what, path, exc)
            tmp.unlink(missing_ok=True)

    def _count(self) -> int:
        return len(self._frames)

    def _frame(self, i: int) -> np.ndarray:
        frame = self._frames[i]
        return np.array(frame) if isinstance(self._frames, np.ndarray) else frame  # a copy off the map


def size_mismatch(image: np.ndarray, size_wh: tuple[int, int], what: str = "images are") -> str | None:
    """Where `image` ((..., H, W)) is not the camera set's `size_wh` (w, h): "<what> WxH, the
    camera set says wxh"; None where it is."""
    h, w = image.shape[-2:]
    if (w, h) == tuple(size_wh):
        return None
    return f"{what} {w}x{h}, the camera set says {size_wh[0]}x{size_wh[1]}"


def first_frames(source: FrameSource, n: int, what: str) -> list[np.ndarray]:
    """Up to `n` frames from the start of `source`; SourceError when it gives none."""
    frames = []
    for _ in range(n):
        img = source.read()
        if img is None:
            break
        frames.append(img)
    if not frames:
        raise SourceError(f"{what} gives no frames for a background model")
    return frames


def decoded_cache_file(folder: Path, footage: Path) -> Path:
    """Where the decoded frames of `footage` are kept: named by its resolved path, size and
    modification time, so that a changed file is decoded again."""
    import hashlib

    st = footage.stat()
    key = hashlib.sha1(f"{footage.resolve()}|{st.st_size}|{st.st_mtime_ns}".encode()).hexdigest()[:20]
    return folder / f"{footage.stem}-{key}.npy"


def open_recorded(path: Path, fps: float) -> FrameSource:
    """A video file or an image folder, whichever `path` is."""
    path = Path(path)
    if path.is_dir():
        return ImageFolderSource(path, fps)
    if path.suffix.lower() in VIDEO_SUFFIXES or path.is_file():
        return VideoSource(path, fps)
    raise SourceError(f"recorded source {path} is neither a video file nor an image folder")


@dataclass(frozen=True)
class CapturedFrame:
    """One image as captured. index: frames read since the start (skipped ones included);
    frame: its frame in the take (a recording's own frame number; a live camera's index);
    capture_ts: seconds, time.time() clock (a lossless replay's: the recording's times
    from the start); take: loop count."""

    camera: str
    index: int
    capture_ts: float
    take: int
    image: np.ndarray | None  # None: it stays on the camera worker's machine (app/cluster/capture.py)
    frame: int = 0
    origin: int = 0  # which capture of the camera took it: a camera worker's number (0 on one machine)


@dataclass
class CaptureStats:
    captured: int = 0
    dropped: int = 0  # overwritten in the queue because the pipeline was behind
    late: int = 0  # recorded frames skipped because reading them fell behind their time
    ended: bool = False
    error: str | None = None
    last_ts: float | None = None
    recent_ts: collections.deque = field(default_factory=lambda: collections.deque(maxlen=100))

    def fps(self) -> float:
        ts = self.recent_ts
        return (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 and ts[-1] > ts[0] else 0.0


class FrameQueue:
    """One camera's captured frames waiting for the show, oldest first, at most `size`: a
    full queue drops its oldest (counted in `stats.dropped`), so that a slow show loses
    frames instead of gathering latency. Thread-safe; a capture puts, the assembler takes."""

    def __init__(self, size: int, stats: CaptureStats) -> None:
        self.size = size
        self.stats = stats
        self._queue: collections.deque[CapturedFrame] = collections.deque()
        self._cond = threading.Condition()

    def put(self, frame: CapturedFrame, wait_while: Callable[[], bool] | None = None) -> None:
        """Queue `frame` (and count it captured); while the queue is full and `wait_while()`
        says so, wait for the show to take one first (a lossless replay)."""
        with self._cond:
            while wait_while is not None and len(self._queue) >= self.size and wait_while():
                self._cond.wait(0.1)
            if len(self._queue) >= self.size:
                self._queue.popleft()
                self.stats.dropped += 1
            self._queue.append(frame)
            self.stats.captured += 1
            self.stats.last_ts = frame.capture_ts
            self.stats.recent_ts.append(frame.capture_ts)
            self._cond.notify_all()

    def clear(self) -> None:
        with self._cond:
            self._queue.clear()
            self._cond.notify_all()

    def end(self, error: str | None = None) -> None:
        """No more frames will come (`error`: why, where it is a fault)."""
        with self._cond:
            if error is not None:
                self.stats.error = error
            self.stats.ended = True
            self._cond.notify_all()

    def wake(self) -> None:
        """Wake whoever waits on the queue (a capture asked to stop)."""
        with self._cond:
            self._cond.notify_all()

    def peek(self) -> CapturedFrame | None:
        with self._cond:
            return self._queue[0] if self._queue else None

    def pop(self) -> CapturedFrame | None:
        with self._cond:
            frame = self._queue.popleft() if self._queue else None
            self._cond.notify_all()
            return frame

    def newest_ts(self) -> float | None:
        """Capture time of the newest frame waiting in the queue."""
        with self._cond:
            return self._queue[-1].capture_ts if self._queue else None

    def wait_for_frame(self, timeout: float) -> bool:
        """Whether a frame waits, after waiting at most `timeout` for one (not once ended)."""
        with self._cond:
            if not self._queue and not self.stats.ended:
                self._cond.wait(timeout)
            return bool(self._queue)


class CaptureThread(threading.Thread):
    """Reads one source into a bounded queue (newest kept), stamping capture times.

    Recorded sources are paced at their fps from `start_ts` (all cameras of a show share it,
    so frame i of every camera carries the same timestamp) and loop when `loop` is set. A
    reader that falls more than a frame behind skips frames (counted as `late`), as a live
    camera would lose them; otherwise one slow reader would never again have a frame of the
    same time as the others. A `lossless` replay is not paced: it hands every frame over,
    waiting while the queue is full, stamped with the recording's own times from
    `start_ts`, so that every frame is estimated however long it takes (a replay to
    compare, or a re-run after the show).
    """

    def __init__(
        self,
        camera: str,
        source: FrameSource,
        *,
        loop: bool,
        start_ts: float,
        queue_size: int = 8,
        lossless: bool = False,
        deliver_fps: float | None = None,
        on_capture: Callable[[CapturedFrame], None] | None = None,
        on_end: Callable[[CaptureStats], None] | None = None,
    ) -> None:
        """`deliver_fps`: a recorded camera that hands over only this many of its frames a
        second (a fault drill: a camera limited by its cable or exposure); the others are
        read and not delivered. `on_capture`: called on this thread with each frame as it
        is queued; `on_end`: with the figures once it has stopped (a camera worker tells
        the console, app/cluster/capture.py)."""
        super().__init__(name=f"capture-{camera}", daemon=True)
        self.deliver_share = None if deliver_fps is None else min(deliver_fps / source.fps, 1.0)
        self.camera = camera
        self.source = source
        self.loop = loop
        self.lossless = lossless and not source.live
        self.start_ts = start_ts
        self.stats = CaptureStats()
        self.frames = FrameQueue(queue_size, self.stats)
        self._halt = threading.Event()
        self.on_capture = on_capture
        self.on_end = on_end

    def run(self) -> None:
        index, take, take_start, period = 0, 0, 0, 1.0 / self.source.fps
        try:
            while not self._halt.is_set():
                ended = False
                if not self.source.live and not self.lossless:
                    behind = int((time.time() - self.start_ts) / period) - index
                    while behind > 1:
                        if not self.source.skip():
                            ended = True  # no frame there to skip: the recording ended
                            break
                        index += 1
                        behind -= 1
                        self.stats.late += 1
                    due = self.start_ts + index * period
                    wait = due - time.time()
                    if wait > 0 and self._halt.wait(wait):
                        break
                img = None if ended else self.source.read()
                if img is None:
                    if self.source.live:
                        raise SourceError(f"camera {self.camera}: the live source stopped delivering frames")
                    if not self.loop:
                        break
                    self.source.rewind()
                    take += 1
                    take_start = index
                    img = self.source.read()
                    if img is None:
                        raise SourceError(f"camera {self.camera}: the source gives no frames after rewinding")
                ts = self.start_ts + index * period if not self.source.live else time.time()
                r = self.deliver_share
                if r is None or index == 0 or int(index * r) != int((index - 1) * r):
                    self._put(CapturedFrame(self.camera, index, ts, take, img, index - take_start))
                index += 1
        except Exception as exc:
            log.exception("capture thread of %s failed", self.camera)
            self.stats.error = str(exc)
        finally:
            self.source.close()
            self.frames.end()
            if self.on_end is not None:
                self.on_end(self.stats)

    def _put(self, frame: CapturedFrame) -> None:
        # a lossless replay waits for the show to take a frame
        self.frames.put(frame, (lambda: not self._halt.is_set()) if self.lossless else None)
        if self.on_capture is not None:
            self.on_capture(frame)

    @property
    def absent(self) -> bool:
        """Never: a camera here that stops delivering ends the show (`stats`)."""
        return False

    def stop(self) -> None:
        self._halt.set()
        self.frames.wake()


class CameraCapture(Protocol):
    """One camera's capture as the frame-set assembler and the show read it: a
    `CaptureThread` on this machine, or an `app.cluster.capture.RemoteCapture` for a camera
    captured on its worker's machine."""

    camera: str
    stats: CaptureStats
    start_ts: float
    frames: FrameQueue  # what the assembler takes

    @property
    def ident(self) -> int | None: ...

    @property
    def absent(self) -> bool:
        """Left out of the frame sets for now (a capture here never is)."""
        ...

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def join(self, timeout: float | None = None) -> None: ...


@dataclass(frozen=True)
class AssembledSet:
    """A frame set plus what the show needs beyond the estimator's input."""

    frame_set: FrameSet
    capture_ts: float  # seconds, time.time(): the latest capture time among the cameras
    take: int
    camera_ts: dict[str, float]  # each camera's own capture time of its frame in the set
    # each camera's frame in the set as its capture numbered it: (origin, index) of
    # `CapturedFrame` (a camera worker takes its frame by these, app/cluster/capture.py)
    captures: dict[str, tuple[int, int]] = field(default_factory=dict)


class FrameSetAssembler:
    """Pairs the cameras' frames by capture time: a set is formed when every camera has a
    frame within `tolerance_s` of the oldest head; older frames that have no partner are
    dropped and counted per camera (`unmatched`). A camera whose capture is `absent` (on a
    cluster, a camera worker gone quiet) is left out of the sets until it delivers again.

    The latency rule of a live show (`max_backlog_s`): a complete set older than the newest
    complete one by more than this is skipped (counted in `skipped`), so that the show works
    on recent frame sets; within the backlog every set is handed over in order (the tracker
    sees every frame while the fit catches up). None: every set, in order (a lossless
    replay).

    Frame numbers and times: a recorded source's own (frame f of the take at f / fps, as
    `vfs estimate` numbers them), or, for live cameras, a running count and the seconds
    since the first set.
    """

    def __init__(
        self,
        threads: Mapping[str, CameraCapture],
        tolerance_s: float,
        max_backlog_s: float | None = None,
        recorded_fps: float | None = None,
    ) -> None:
        if not threads:
            raise SourceError("a show needs at least one camera source")
        self.threads = threads
        self.tolerance_s = tolerance_s
        self.max_backlog_s = max_backlog_s
        self.recorded_fps = recorded_fps
        self.unmatched = dict.fromkeys(threads, 0)
        self.skipped = 0
        self._t0: float | None = None
        self._frame = 0

    def ended(self) -> bool:
        return any(t.stats.ended and t.frames.peek() is None for t in self.threads.values())

    def next(self, timeout_s: float = 0.5) -> AssembledSet | None:
        """The next complete frame set, or None when none formed within the timeout."""
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            heads = {}
            present = self.present()
            if not present:
                time.sleep(min(0.01, max(0.0, deadline - time.time())))
                continue
            for name, th in present.items():
                if not th.frames.wait_for_frame(max(0.0, deadline - time.time())):
                    break
                head = th.frames.peek()
                if head is not None:
                    heads[name] = head
            if len(heads) < len(present):
                if self.ended():
                    return None
                continue
            newest = max(h.capture_ts for h in heads.values())
            stale = [n for n, h in heads.items() if h.capture_ts < newest - self.tolerance_s]
            if stale:
                for n in stale:  # no partner can come for these any more
                    self.threads[n].frames.pop()
                    self.unmatched[n] += 1
                continue
            frames = {n: self.threads[n].frames.pop() for n in heads}
            got = {n: f for n, f in frames.items() if f is not None}
            if self.max_backlog_s is not None and self._newer_than(newest + self.max_backlog_s):
                self.skipped += 1  # a complete set this much newer waits: skip to it
                continue
            images = {n: f.image for n, f in got.items() if f.image is not None}
            take = max(f.take for f in got.values())
            if self._t0 is None:
                self._t0 = newest
            if self.recorded_fps is not None:
                frame = max(f.frame for f in got.values())
                fs = FrameSet(frame, frame / self.recorded_fps, images)
            else:
                fs = FrameSet(self._frame, newest - self._t0, images)
            self._frame += 1
            captures = {n: (f.origin, f.index) for n, f in got.items()}
            return AssembledSet(fs, newest, take, {n: f.capture_ts for n, f in got.items()}, captures)
        return None

    def present(self) -> dict[str, CameraCapture]:
        """The cameras a frame set is made of now: all, but those whose capture says it is
        `absent` (a camera worker gone quiet while a spare takes over, app/cluster/capture.py)."""
        return {n: th for n, th in self.threads.items() if not th.absent}

    def _newer_than(self, ts: float) -> bool:
        """Whether every camera holds a frame captured after `ts` (a complete set newer
        than it can be formed)."""
        for th in self.present().values():
            newest = th.frames.newest_ts()
            if newest is None or newest <= ts:
                return False
        return True
