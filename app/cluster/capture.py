"""A live camera captured on the machine it is wired to (`vfs serve --cluster` with live
cameras): no image crosses the network but a preview now and then.

The camera's worker opens the device there (`WorkerCapture`) and runs a `CaptureThread`
(app/console/sources.py) into a queue of its own. It tells the console of each frame as it
is captured: its index, capture time, take and frame number, some tens of bytes. Those
capture times are the worker machine's clock, so the machines' clocks must agree to well
under half a frame (PTP, or chrony on the show's network); the camera health's skew figure
shows where they do not.

On the console a `RemoteCapture` stands where a capture thread stands on one machine: the
frame-set assembler pairs the cameras' frames by those times, the latency rule skips as it
does, and each frame set sent names each camera's frame by its (worker number, index). The
worker takes that frame from its queue (`WorkerCapture.frame`). After observing a frame, at
most every PREVIEW_S, the worker sends a JPEG of it with its frame-set number, for the
console's overlays and bump check (`CaptureListener` takes them in).

The messages on the console's capture inbox (app/cluster/channels.py):
  ("captured", camera, worker number, index, capture_ts, take, frame)
  ("ended", camera, worker number, error)     the device failed or stopped delivering
  ("preview", camera, worker number, frame set, JPEG bytes)
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping

import cv2
import numpy as np

from app.cluster.channels import Inbox, Outbox
from app.console.sources import (
    BACKGROUND_FRAMES,
    CapturedFrame,
    CaptureStats,
    CaptureThread,
    FrameQueue,
    LiveSource,
    first_frames,
)

log = logging.getLogger(__name__)

#: Seconds between a camera's previews: more keeps the overlays fresher, and costs a JPEG
#: (tens of kB) on the network each time.
PREVIEW_S = 0.1
PREVIEW_QUALITY = 80
#: Frames a worker keeps beyond what the console may still ask for: the frame sets in flight.
WORKER_QUEUE_MARGIN = 32
#: Seconds without word of a capture after which the console leaves a camera out of the
#: frame sets (its worker died, or its machine or link stalls), so that the others go on:
#: shorter drops a slow camera sooner, longer holds every camera back longer when one is gone.
SILENT_S = 0.25


class WorkerCapture:
    """A live camera opened on its worker's machine.

    Args:
        camera: the camera's name.
        device: an OpenCV device index ("0") or a stream URL, as that machine sees it.
        fps: the camera's rate where the device does not say.
        queue_size: frames kept for the console to ask for (older ones are dropped).
    """

    def __init__(self, camera: str, device: str, fps: float, queue_size: int) -> None:
        self.camera = camera
        self.device = device
        self.source = LiveSource(device, fps)  # SourceError names the device
        self.queue_size = queue_size + WORKER_QUEUE_MARGIN
        self.thread: CaptureThread | None = None
        self._out: Outbox | None = None

    def background(self, count: int = BACKGROUND_FRAMES) -> list[np.ndarray]:
        """The first `count` frames, with the stage empty: the camera's background model."""
        return first_frames(self.source, count, f"live camera {self.camera} ({self.device})")

    def start(self, console_address: str, number: int) -> None:
        """Capture from now on, telling the console at `console_address` of every frame as
        worker `number` of the camera (once; a second call does nothing)."""
        if self.thread is not None:
            return
        out = self._out = Outbox(console_address)  # this capture thread's alone: a socket is not shared

        def captured(f: CapturedFrame) -> None:
            out.send(("captured", self.camera, number, f.index, f.capture_ts, f.take, f.frame))

        def ended(stats: CaptureStats) -> None:
            if stats.error is not None:  # a fault; a capture told to stop says nothing
                out.send(("ended", self.camera, number, stats.error))

        self.thread = CaptureThread(
            self.camera,
            self.source,
            loop=False,
            start_ts=time.time(),
            queue_size=self.queue_size,
            on_capture=captured,
            on_end=ended,
        )
        self.thread.start()

    def frame(self, index: int) -> np.ndarray | None:
        """(H, W) uint8 grey, the frame captured as `index`; None when it is gone (dropped:
        the console asked too late) or was never captured here. Older frames are dropped."""
        if self.thread is None:
            return None
        while (head := self.thread.frames.peek()) is not None and head.index < index:
            self.thread.frames.pop()
        if head is None or head.index != index:
            return None
        self.thread.frames.pop()
        return head.image

    def stop(self) -> None:
        if self.thread is not None:
            self.thread.stop()
            self.thread.join(2.0)
        else:
            self.source.close()
        if self._out is not None:
            self._out.close()


class RemoteCapture:
    """A camera captured on its worker's machine, as the console's assembler and show see
    it (`app.console.sources.CameraCapture`). Its frames carry no image: the worker keeps
    them. `start` asks the worker to capture; a new worker of the camera (a spare that took
    over) drops the frames of the one before, which nobody can take any more."""

    def __init__(self, camera: str, queue_size: int, start: Callable[[str], None]) -> None:
        self.camera = camera
        self.stats = CaptureStats()
        self.start_ts = 0.0  # a live camera stamps its own times
        self._start = start
        self.frames = FrameQueue(queue_size, self.stats)
        self._lock = threading.Lock()
        self._started = False
        self._origin = -1
        self._heard: float | None = None  # monotonic seconds of the last word of a capture
        #: the newest preview: (frame set, JPEG bytes), decoded on demand.
        self._preview: tuple[int, bytes] | None = None
        self._decoded: tuple[int, np.ndarray] | None = None

    @property
    def ident(self) -> int | None:
        return 1 if self._started else None

    @property
    def absent(self) -> bool:
        """No word of a capture for SILENT_S (after the first) and no frame of it waiting:
        the frame sets go on without this camera until its worker, or the one that takes it
        over, delivers again. A camera whose device stopped (`stats.ended`) is not absent:
        as on one machine, the show ends with its error."""
        heard = self._heard
        silent = heard is not None and time.monotonic() - heard > SILENT_S
        return silent and not self.stats.ended and self.frames.peek() is None

    def start(self) -> None:
        self._started = True
        self._start(self.camera)

    def stop(self) -> None:
        self.frames.end()

    def join(self, timeout: float | None = None) -> None:
        """Nothing to wait for here: the capture runs on the worker."""

    def captured(self, origin: int, index: int, capture_ts: float, take: int, frame: int) -> None:
        """A frame the worker `origin` captured."""
        with self._lock:
            if origin < self._origin:
                return  # a dead worker's last word
            if origin > self._origin:
                self._origin = origin
                self.frames.clear()
            self._heard = time.monotonic()
            self.frames.put(CapturedFrame(self.camera, index, capture_ts, take, None, frame, origin))

    def ended(self, origin: int, error: str | None) -> None:
        """The worker's device stopped delivering."""
        with self._lock:
            if origin >= self._origin:
                self.frames.end(error or f"camera {self.camera}: the live source stopped delivering frames")

    def preview(self, frame: int, jpeg: bytes) -> None:
        self._preview = (frame, jpeg)

    def newest_preview(self) -> tuple[int, np.ndarray] | None:
        """(frame set, (H, W) uint8 grey image) of the newest preview, or None before one."""
        got = self._preview
        if got is None:
            return None
        done = self._decoded
        if done is None or done[0] != got[0]:
            img = cv2.imdecode(np.frombuffer(got[1], np.uint8), cv2.IMREAD_GRAYSCALE)
            if img is None:
                return None
            done = self._decoded = (got[0], np.asarray(img, np.uint8))
        return done


def preview_jpeg(image: np.ndarray) -> bytes:
    """A preview of `image` ((H, W) uint8 grey) as JPEG."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, PREVIEW_QUALITY])
    if not ok:
        raise ValueError("JPEG encoding of a preview failed")
    return buf.tobytes()


class CaptureListener:
    """The console's capture inbox, read on a thread of its own: every camera worker's
    word of its captures and previews, handed to that camera's `RemoteCapture`."""

    def __init__(self, host: str, captures: Mapping[str, RemoteCapture]) -> None:
        self.captures = captures
        self.inbox = Inbox(host)
        self.address = self.inbox.address
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cluster-captures", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._halt.is_set():
            got = self.inbox.receive(0.1)
            if got is None:
                continue
            msg = got[0]
            cap = self.captures.get(msg[1])
            if cap is None:
                continue
            if msg[0] == "captured":
                cap.captured(*msg[2:])
            elif msg[0] == "ended":
                cap.ended(msg[2], msg[3])
            elif msg[0] == "preview":
                cap.preview(msg[3], msg[4])

    def close(self) -> None:
        self._halt.set()
        self._thread.join(2.0)
        self.inbox.close()
