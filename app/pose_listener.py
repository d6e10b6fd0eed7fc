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
