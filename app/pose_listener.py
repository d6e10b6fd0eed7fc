"""A small reference client of /ws/pose: prints the skeleton it was told, then the message
rate and the latencies it sees (capture -> send, send -> receive) every few seconds.
`vfs listen` runs it; a renderer binds the same way (docs/stream.md)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable

import numpy as np


def listen(
    url: str, token: str | None, seconds: float | None, echo: Callable[[str], None], every_s: float = 2.0
) -> dict:
    """Receive until `seconds` pass (None: until interrupted); returns the final figures."""
    from websockets.sync.client import connect

    headers = {"Authorization": f"Bearer {token}"} if token else None
    t_end = None if seconds is None else time.time() + seconds
    lat_send: list[float] = []
    lat_recv: list[float] = []
    n, window_start, last_report = 0, time.time(), time.time()
    summary: dict = {}
    with connect(url, additional_headers=headers, open_timeout=10) as ws:
        while t_end is None or time.time() < t_end:
            try:
                text = ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            now = time.time()
            msg = json.loads(text)
            if msg["type"] == "hello":
                sk = msg["skeleton"]
                echo(
                    f"hello: show {msg['show']}, {len(sk['joints'])} joints ({', '.join(sk['joints'][:4])}, ...), "
                    f"units {msg['units']}, up {msg['axes']['up']}"
                )
                continue
            if msg["type"] == "take":
                echo(f"take {msg['take']} of show {msg['show']} begins (run {msg['run'] + 1})")
                continue
            if msg["type"] != "frame":  # a kind of message this client does not know: skipped
                continue
            n += 1
            lat_send.append(msg["send_ts"] - msg["capture_ts"])
            lat_recv.append(now - msg["send_ts"])
            if now - last_report >= every_s:
                summary = _figures(n, now - window_start, lat_send, lat_recv)
                echo(
                    f"{summary['rate_hz']:.1f} messages/s; capture->send p50 {summary['capture_to_send_ms_p50']:.1f} "
                    f"p99 {summary['capture_to_send_ms_p99']:.1f} ms; send->receive p50 "
                    f"{summary['send_to_receive_ms_p50']:.2f} p99 {summary['send_to_receive_ms_p99']:.2f} ms"
                )
                n, window_start, last_report = 0, now, now
                lat_send, lat_recv = [], []
    if n:  # the last, partial window
        summary = _figures(n, time.time() - window_start, lat_send, lat_recv)
    return summary


def _figures(n: int, seconds: float, lat_send: list[float], lat_recv: list[float]) -> dict:
    s, r = np.array(lat_send) * 1e3, np.array(lat_recv) * 1e3
    return {
        "messages": n,
        "rate_hz": n / seconds if seconds > 0 else 0.0,
        "capture_to_send_ms_p50": float(np.percentile(s, 50)),
        "capture_to_send_ms_p99": float(np.percentile(s, 99)),
        "send_to_receive_ms_p50": float(np.percentile(r, 50)),
        "send_to_receive_ms_p99": float(np.percentile(r, 99)),
    }


def _bind(text: str, default_port: int) -> tuple[str, int]:
    """`[HOST:]PORT` -> (host, port); the host defaults to every interface's."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "0.0.0.0", text
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"{text!r}: give [HOST:]PORT with a port in 1..65535 (default {default_port})")
    return host or "0.0.0.0", int(port)


def _report(protocol: str, n: int, seconds: float, joints: dict[str, np.ndarray], echo: Callable[[str], None]) -> dict:
    head = joints.get("Head")
    where = "" if head is None else f", Head at {np.round(head, 3).tolist()} m (our frame)"
    echo(f"{protocol}: {n / seconds:.1f} frames/s, {len(joints)} bones rebuilt{where}")
    return {"frames": n, "rate_hz": n / seconds if seconds > 0 else 0.0, "bones": len(joints)}


def listen_vmc(
    bind: str,
    seconds: float | None,
    echo: Callable[[str], None],
    on_frame: Callable[[float, dict[str, np.ndarray]], None] | None = None,
    every_s: float = 2.0,
) -> dict:
    """A VMC receiver (the Marionette role) on UDP `[HOST:]PORT` with python-osc: every
    bundle's `/VMC/Ext/Bone/Pos` are chained into world positions (our frame), handed to
    `on_frame(t, bone -> (3,) metres)` when its `/VMC/Ext/T` arrives. Returns the figures."""
    from pythonosc.dispatcher import Dispatcher
    from pythonosc.osc_server import BlockingOSCUDPServer

    from estimator.humanoid import UNITY, received_world_positions

    bones: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    counts = {"n": 0}
    latest: dict[str, np.ndarray] = {}

    def bone(_: str, name: str, px: float, py: float, pz: float, qx: float, qy: float, qz: float, qw: float) -> None:
        bones[name] = (np.array([px, py, pz]), np.array([qw, qx, qy, qz]))

    def frame_time(_: str, t: float) -> None:
        joints = received_world_positions(bones, UNITY)
        counts["n"] += 1
        latest.clear()
        latest.update(joints)
        if on_frame is not None:
            on_frame(float(t), joints)

    dispatcher = Dispatcher()
    dispatcher.map("/VMC/Ext/Bone/Pos", bone)
    dispatcher.map("/VMC/Ext/T", frame_time)
    server = BlockingOSCUDPServer(_bind(bind, 39539), dispatcher)
    server.timeout = 0.5
    return _receive_until(server.handle_request, server.server_close, "vmc", seconds, counts, latest, echo, every_s)


def listen_livelink(
    bind: str,
    seconds: float | None,
    echo: Callable[[str], None],
    on_frame: Callable[[float, dict[str, np.ndarray]], None] | None = None,
    every_s: float = 2.0,
) -> dict:
    """A Live Link JSON receiver on UDP `[HOST:]PORT`: each datagram's subjects' bones are
    chained into world positions (our frame) and handed to `on_frame(t, bone -> (3,)
    metres)`, t the subject's `Time` (seconds; NaN where a sender gives none). Returns the
    figures."""
    import socket

    from estimator.humanoid import UNREAL, received_world_positions

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(_bind(bind, 54321))
    sock.settimeout(0.5)
    counts = {"n": 0}
    latest: dict[str, np.ndarray] = {}

    def one() -> None:
        try:
            data, _ = sock.recvfrom(1 << 16)
        except TimeoutError:
            return
        for body in json.loads(data).values():
            bones = {
                b["Name"]: (np.array(b["Location"], float), np.array([b["Rotation"][3], *b["Rotation"][:3]], float))
                for b in body.get("Bone", [])
            }
            joints = received_world_positions(bones, UNREAL)
            counts["n"] += 1
            latest.clear()
            latest.update(joints)
            if on_frame is not None:
                on_frame(float(body.get("Time", float("nan"))), joints)

    return _receive_until(one, sock.close, "livelink", seconds, counts, latest, echo, every_s)


def _receive_until(
    handle: Callable[[], None],
    close: Callable[[], None],
    protocol: str,
    seconds: float | None,
    counts: dict[str, int],
    latest: dict[str, np.ndarray],
    echo: Callable[[str], None],
    every_s: float,
) -> dict:
    t0 = last = time.time()
    reported = 0
    summary: dict = {}
    try:
        while seconds is None or time.time() - t0 < seconds:
            handle()
            now = time.time()
            if now - last >= every_s:
                summary = _report(protocol, counts["n"] - reported, now - last, latest, echo)
                reported, last = counts["n"], now
    finally:
        close()
    return summary | {"total_frames": counts["n"]}
