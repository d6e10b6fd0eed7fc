"""The pose in the formats renderers already read: VMC (OSC over UDP) and Unreal Live Link
JSON (UDP), sent to the targets of a show (docs/stream.md has both formats, the bone map
and the frame conversions).

The show thread only hands each estimate over (`PoseSender.offer`: a put into a small
queue that never waits); a sender process encodes and sends the newest frame waiting, so
that its Python never competes with the fit for the show's interpreter. UDP never waits for
a receiver, so a target that does not answer never slows the show.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import logging
import multiprocessing as mp
import queue
import re
import socket
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from estimator.frames import Estimate
from estimator.humanoid import UNITY, UNREAL, HumanoidRig
from estimator.numbers import Integer
from estimator.skeleton import Skeleton

log = logging.getLogger(__name__)

#: The ports the receivers listen on by default (EVMC4U, VMC4UE, VMC4B; JSONLiveLink).
DEFAULT_PORTS = {"vmc": 39539, "livelink": 54321}

#: A host name (RFC 1123 labels) or an IPv4/IPv6 address.
_HOSTNAME = re.compile(
    r"^(?=.{1,253}$)([A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$"
)


class OutputTarget(BaseModel):
    """Where a show's pose goes: a receiver's host and UDP port, and its protocol."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    protocol: Literal["vmc", "livelink"] = Field(description="vmc: OSC, the VMC protocol; livelink: Live Link JSON")
    host: str = Field(description="the receiver's host name or IP address")
    port: Integer = Field(ge=1, le=65535, description="its UDP port (VMC receivers: 39539; JSONLiveLink: 54321)")

    @field_validator("host")
    @classmethod
    def _a_host(cls, v: str) -> str:
        try:
            ipaddress.ip_address(v)
            return v
        except ValueError:
            pass
        if not _HOSTNAME.match(v):
            raise ValueError(f"{v!r} is neither an IP address nor a host name")
        return v

    @staticmethod
    def parse(protocol: Literal["vmc", "livelink"], text: str) -> OutputTarget:
        """`HOST:PORT` (or `HOST`, for the protocol's default port); ValueError says why not."""
        host, sep, port = text.rpartition(":")
        if not sep:
            host, port = text, str(DEFAULT_PORTS[protocol])
        if not port.isdigit():
            raise ValueError(f"{text!r}: the port must be a number (HOST:PORT)")
        return OutputTarget(protocol=protocol, host=host.strip("[]"), port=int(port))


def vmc_bundle(rig: HumanoidRig, skeleton: Skeleton, rotations: np.ndarray, root: np.ndarray, t: float) -> bytes:
    """One VMC bundle (the Performer's messages): `/VMC/Ext/Root/Pos` (the stage origin),
    one `/VMC/Ext/Bone/Pos` per humanoid bone (its local position and rotation in Unity's
    frame; Hips relative to the root), `/VMC/Ext/OK` and `/VMC/Ext/T` (seconds)."""
    from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
    from pythonosc.osc_message_builder import OscMessageBuilder

    positions, quats = rig.local_transforms(skeleton, rotations, root, UNITY)
    bundle = OscBundleBuilder(IMMEDIATELY)

    def message(address: str, *args: str | int | float) -> None:
        m = OscMessageBuilder(address)
        for a in args:
            m.add_arg(a)
        bundle.add_content(m.build())

    message("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    for name, p, q in zip(rig.names, positions.tolist(), quats.tolist(), strict=True):
        message("/VMC/Ext/Bone/Pos", name, p[0], p[1], p[2], q[1], q[2], q[3], q[0])  # quaternion x, y, z, w
    message("/VMC/Ext/OK", 1)
    message("/VMC/Ext/T", float(t))
    return bytes(bundle.build().dgram)


def livelink_json(
    rig: HumanoidRig, skeleton: Skeleton, rotations: np.ndarray, root: np.ndarray, subject: str, t: float
) -> bytes:
    """One Live Link JSON datagram (the JSONLiveLink plugin's animation role): the subject's
    bones with Name, Parent (index, -1 for the root), Location (cm), Rotation (x, y, z, w)
    and Scale, relative to the parent bone, in Unreal's frame; and `Time` (seconds, ours:
    the plugin reads only the bones)."""
    positions, quats = rig.local_transforms(skeleton, rotations, root, UNREAL)
    bones = [
        {
            "Name": name,
            "Parent": parent,
            "Location": [round(v, 4) for v in p],
            "Rotation": [round(q[1], 7), round(q[2], 7), round(q[3], 7), round(q[0], 7)],
            "Scale": [1.0, 1.0, 1.0],
        }
        for name, parent, p, q in zip(rig.names, rig.parents, positions.tolist(), quats.tolist(), strict=True)
    ]
    return json.dumps({subject: {"Time": round(float(t), 6), "Bone": bones}}, separators=(",", ":")).encode()


@dataclass
class SenderStats:
    """What the sender did: frames handed over, datagrams sent, frames dropped because a
    newer one came before they were sent, send errors (the last one's text)."""

    offered: int = 0
    sent: int = 0
    replaced: int = 0
    errors: int = 0
    last_error: str | None = None


def _address(target: OutputTarget, resolved: dict[OutputTarget, tuple], family: int) -> tuple:
    """The target's socket address, looked up once (a host name's DNS answer is kept)."""
    if target not in resolved:
        resolved[target] = socket.getaddrinfo(target.host, target.port, family, socket.SOCK_DGRAM)[0][4]
    return resolved[target]


def _send_loop(frames: Any, counters: Any, targets: list[OutputTarget], skeleton: Skeleton, subject: str) -> None:
    """The sender process: encode the newest frame waiting and send it to every target,
    until None arrives. counters: shared (sent, replaced, errors)."""
    rig = HumanoidRig.of(skeleton)
    family = socket.AF_INET6 if any(":" in t.host for t in targets) else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    resolved: dict[OutputTarget, tuple] = {}
    try:
        while (item := frames.get()) is not None:
            while True:  # only the newest counts
                try:
                    newer = frames.get_nowait()
                except queue.Empty:
                    break
                if newer is None:
                    return
                item = newer
                counters[1] += 1
            rotations, root, t = item
            vmc = livelink = None
            for target in targets:
                if target.protocol == "vmc":
                    vmc = vmc or vmc_bundle(rig, skeleton, rotations, root, t)
                    data = vmc
                else:
                    livelink = livelink or livelink_json(rig, skeleton, rotations, root, subject, t)
                    data = livelink
                try:
                    sock.sendto(data, _address(target, resolved, family))
                except OSError:  # unreachable, refused, buffer full: the next frame tries again
                    counters[2] += 1
            counters[0] += 1
    except (KeyboardInterrupt, EOFError):
        pass
    finally:
        sock.close()


class PoseSender:
    """Sends each show frame's smoothed pose to UDP targets from a process of its own, so
    that encoding and sending never take the show's interpreter: `offer(estimate, t)` only
    puts the pose in a small queue (dropping it when the queue is full: the sender is behind,
    and the newest frames matter); `close()` stops the process."""

    #: Frames that may wait for the sender (it sends the newest of them).
    QUEUE = 4

    def __init__(self, targets: list[OutputTarget], skeleton: Skeleton, subject: str = "vfs") -> None:
        self.targets = list(targets)
        ctx = mp.get_context("spawn")  # not fork: the show's process has threads (numba, OpenCV)
        self._frames: Any = ctx.Queue(self.QUEUE)
        self._counters: Any = ctx.Array("q", 3, lock=False)
        self._offered = 0
        self._dropped = 0
        self._proc = ctx.Process(
            target=_send_loop,
            args=(self._frames, self._counters, self.targets, skeleton, subject),
            name="vfs-pose-sender",
            daemon=True,
        )
        self._proc.start()

    @property
    def stats(self) -> SenderStats:
        sent, replaced, errors = (int(v) for v in self._counters)
        return SenderStats(self._offered, sent, replaced + self._dropped, errors)

    def offer(self, e: Estimate, t: float) -> None:
        """Hand the estimate's smoothed pose over, stamped `t` (seconds since the show's first
        frame set, growing across the takes of a looping recording); nothing is sent before
        her first posture. Never waits."""
        if e.smoothed_rotations is None or e.smoothed_joints is None:
            return
        self._offered += 1
        try:
            self._frames.put_nowait((e.smoothed_rotations, e.smoothed_joints[0], float(t)))
        except queue.Full:
            self._dropped += 1

    def close(self) -> None:
        with contextlib.suppress(queue.Full, OSError, ValueError):
            self._frames.put(None, timeout=1.0)
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(2.0)
        self._frames.close()
