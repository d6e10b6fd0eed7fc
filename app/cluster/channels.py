"""The per-frame data channels between the cluster's actors: ZeroMQ sockets, one message a
pickled tuple.

Why not Ray's actor calls for the frames: `make bench-cluster` sends one hop between two
actors at six cameras' rate both ways, and the calls cost several times the CPU per
message of a socket (Ray's processes take part in every call). Ray still places, starts,
warms and watches the actors; the frames go over these sockets between them.

The messages (every channel is ordered; a PULL socket takes from every peer that pushes
to it):
  driver -> a camera worker   ("frame", frame, t, image or None, take), ("reset",),
                              ("fitter", address), ("stop",)
  driver -> the fitter        ("frame", frame, t, {camera: worker number}, posture_every),
                              ("dead", camera, worker number), ("reset", take), ("stop",)
  a camera worker -> fitter   ("result", camera, worker number, take, CameraResult)

A take counts the performances (resets); a result of an earlier one is dropped. A frame
set's word from the driver and its results from the workers travel on different sockets,
so the fitter keeps results that come first until the word does.
  the fitter -> driver        FitResult
"""

from __future__ import annotations

import pickle
from typing import Any

import zmq

#: Messages a socket holds for a peer that does not take them (a dead one) before it drops
#: new ones: a few seconds of frame sets.
HIGH_WATER_MARK = 512
#: The TCP ports the inboxes bind (one per actor and one for the driver), so that a firewall
#: between the machines can open just these (docs/cluster.md).
DATA_PORTS = (20000, 20999)


class Inbox:
    """A PULL socket bound on this machine: what the peers that connect to it send."""

    def __init__(self, host: str) -> None:
        self.sock: Any = zmq.Context.instance().socket(zmq.PULL)
        self.sock.setsockopt(zmq.RCVHWM, HIGH_WATER_MARK)
        self.sock.setsockopt(zmq.LINGER, 0)
        port: int = self.sock.bind_to_random_port(f"tcp://{host}", DATA_PORTS[0], DATA_PORTS[1] + 1)
        self.address = f"tcp://{host}:{port}"
        self.poller = zmq.Poller()
        self.poller.register(self.sock, zmq.POLLIN)

    def receive(self, timeout_s: float | None) -> tuple[Any, int] | None:
        """The next message and its size in bytes, or None after `timeout_s` (None: wait)."""
        ms = None if timeout_s is None else max(0, round(timeout_s * 1e3))
        if not self.poller.poll(ms):
            return None
        data = self.sock.recv(copy=False)
        return pickle.loads(data.buffer), len(data.buffer)

    def close(self) -> None:
        self.sock.close(0)


class Outbox:
    """A PUSH socket connected to one peer's inbox; a message the peer cannot take now (it
    is gone, or far behind) is dropped, never waited for."""

    def __init__(self, address: str) -> None:
        self.sock: Any = zmq.Context.instance().socket(zmq.PUSH)
        self.sock.setsockopt(zmq.SNDHWM, HIGH_WATER_MARK)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(address)
        self.address = address

    def send(self, message: Any) -> bool:
        """Whether the message was queued for the peer (never, once closed)."""
        if self.sock.closed:
            return False
        try:
            # Copied into the message, not lent (copy=False): a large message lent to libzmq
            # is freed by pyzmq's garbage-collector thread, which the interpreter's exit can
            # cut off inside libzmq, and that aborts the process. A copy costs far less
            # than the pickling.
            self.sock.send(pickle.dumps(message, protocol=5), zmq.NOBLOCK)
        except zmq.Again:
            return False
        return True

    def close(self) -> None:
        self.sock.close(0)
