"""The pose stream to the clothing renderer (docs/stream.md): message building and fan-out.

`hello_message` describes the skeleton once; `frame_message` is one estimated frame. Both
are JSON text. `LatestHub` fans messages out to websocket clients: every client has a slot
holding only the newest message, so a client that reads slowly (or never) skips messages and
never delays the others or the pipeline.
"""

from __future__ import annotations

import asyncio
import collections
import json
import threading
import time
from typing import Any

import numpy as np

from estimator.frames import Estimate
from estimator.skeleton import Skeleton

STREAM_VERSION = 1


def hello_message(skeleton: Skeleton, show_id: int | None, camera_fps: float) -> str:
    """Everything a renderer needs to bind the stream to its rig. `camera_fps` is the cameras'
    rate, the most frames a second the show can send (`fps` repeats it for clients of the
    first release); the rate it does send follows from the frames' timestamps."""
    return json.dumps(
        {
            "type": "hello",
            "version": STREAM_VERSION,
            "show": show_id,
            "camera_fps": camera_fps,
            "fps": camera_fps,
            "units": "m",
            "axes": {"up": "+y", "floor": "xz", "body_forward": "+z", "handedness": "right"},
            "rotations": "local, quaternion wxyz, parent frame; rest orientations are the identity",
            "timestamps": "seconds since the Unix epoch (time.time() of the server)",
            "skeleton": {
                "joints": list(skeleton.names),
                "parents": list(skeleton.parents),
                "rest_offsets": np.round(skeleton.rest_offsets, 5).tolist(),
            },
        }
    )


def take_message(show_id: int, take: int, run: int, capture_ts: float) -> str:
    """A take begins: a new run of the show (`run` counts them from 0) or a new pass over a
    looping recording; its frames follow, carrying `take`."""
    return json.dumps({"type": "take", "show": show_id, "take": take, "run": run, "capture_ts": round(capture_ts, 6)})


def _quats(q: np.ndarray | None) -> list[list[float]] | None:
    return None if q is None else np.round(q, 6).tolist()


def frame_body(e: Estimate, show_id: int | None, capture_ts: float, estimate_ts: float) -> dict[str, Any]:
    """One frame's message without its send timestamp (added per client at send time)."""
    root = e.smoothed_joints[0] if e.smoothed_joints is not None else None
    return {
        "type": "frame",
        "show": show_id,
        "frame": e.frame,
        "t": round(e.t, 6),
        "capture_ts": round(capture_ts, 6),
        "estimate_ts": round(estimate_ts, 6),
        "position": None if e.position is None else np.round(e.position, 5).tolist(),
        "root_position": None if root is None else np.round(root, 5).tolist(),
        "raw_root_position": None if e.joints is None else np.round(e.joints[0], 5).tolist(),
        "rotations": _quats(e.smoothed_rotations),
        "raw_rotations": _quats(e.rotations),
        "posture_index": e.posture_index,
        "posture_estimated": e.posture_estimated,
        "posture_frame": e.posture_frame,
        "playhead": None if e.playhead is None else round(e.playhead, 3),
        "score": None if e.score is None else round(e.score, 5),
    }


def with_send_ts(prefix: str) -> tuple[str, float]:
    """Close a message prefix (its JSON without the final brace) with the send time; returns
    the message and that time (seconds, time.time())."""
    now = round(time.time(), 6)
    return f'{prefix}, "send_ts": {now:.6f}}}', now


def message_prefix(body: dict[str, Any]) -> str:
    text = json.dumps(body)
    return text[:-1]


class ClientSlot:
    """The newest message for one client, and an event to wake its writer."""

    def __init__(self) -> None:
        self.prefix: str | None = None
        self.capture_ts = 0.0
        self.event = asyncio.Event()
        self.skipped = 0
        self.sent = 0

    def offer(self, prefix: str, capture_ts: float) -> None:
        if self.prefix is not None:
            self.skipped += 1
        self.prefix, self.capture_ts = prefix, capture_ts
        self.event.set()

    def take(self) -> tuple[str, float] | None:
        prefix, self.prefix = self.prefix, None
        self.event.clear()
        return None if prefix is None else (prefix, self.capture_ts)


class LatestHub:
    """Fan-out from the pipeline thread to the event loop's websocket writers."""

    def __init__(self) -> None:
        self._slots: set[ClientSlot] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()
        self.hello: str | None = None
        # The newest take message: every client gets it (once) before the next frame it sends.
        self.take: str | None = None
        self.published = 0
        # seconds from capture to the websocket send, of recent messages to any client
        self.capture_to_send: collections.deque[float] = collections.deque(maxlen=2000)

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop

    def new_show(self, hello: str) -> None:
        """A show (or a run of it) starts: its hello, no take yet, and fresh send timings."""
        self.hello, self.take = hello, None
        self.capture_to_send.clear()

    def subscribe(self) -> ClientSlot:
        slot = ClientSlot()
        with self._lock:
            self._slots.add(slot)
        return slot

    def unsubscribe(self, slot: ClientSlot) -> None:
        with self._lock:
            self._slots.discard(slot)

    @property
    def clients(self) -> int:
        return len(self._slots)

    def publish(self, prefix: str, capture_ts: float) -> None:
        """Called from any thread: hand the message to every client's slot (in the loop)."""
        self.published += 1
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with self._lock:
            slots = list(self._slots)
        if slots:
            loop.call_soon_threadsafe(_offer_all, slots, prefix, capture_ts)


def _offer_all(slots: list[ClientSlot], prefix: str, capture_ts: float) -> None:
    for s in slots:
        s.offer(prefix, capture_ts)
