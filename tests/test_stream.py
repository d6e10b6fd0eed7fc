"""The pose stream's messages and its latest-only fan-out."""

from __future__ import annotations

import asyncio
import json

import numpy as np

from app.console.pose_hub import LatestHub, frame_body, hello_message, message_prefix, with_send_ts
from estimator.frames import Estimate
from estimator.skeleton import Skeleton


def _skeleton() -> Skeleton:
    return Skeleton(("Hips", "Spine", "Head"), (-1, 0, 1), np.array([[0, 0.9, 0], [0, 0.2, 0], [0, 0.3, 0]]))


def _estimate(frame: int) -> Estimate:
    q = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
    j = np.array([[0.0, 0.9, 1.0], [0, 1.1, 1.0], [0, 1.4, 1.0]])
    return Estimate(
        frame, frame / 100, np.array([0.0, 0.9, 1.0]), 7, True, 1.5, {"cam0": 0.8}, q, j, q, j, 3.0, "front"
    )


def test_hello_describes_the_skeleton() -> None:
    hello = json.loads(hello_message(_skeleton(), 4, 100.0))
    assert hello["type"] == "hello" and hello["show"] == 4 and hello["units"] == "m"
    assert hello["skeleton"]["joints"] == ["Hips", "Spine", "Head"]
    assert hello["skeleton"]["parents"] == [-1, 0, 1]
    assert hello["skeleton"]["rest_offsets"][2] == [0, 0.3, 0]


def test_frame_message_carries_rotations_positions_and_timestamps() -> None:
    body = frame_body(_estimate(12), 4, capture_ts=100.0, estimate_ts=100.02)
    text, sent = with_send_ts(message_prefix(body))
    msg = json.loads(text)
    assert msg["send_ts"] == sent
    assert msg["frame"] == 12 and msg["show"] == 4
    assert msg["capture_ts"] == 100.0 and msg["estimate_ts"] == 100.02 and msg["send_ts"] > 1e9
    assert np.array(msg["rotations"]).shape == (3, 4) and np.array(msg["raw_rotations"]).shape == (3, 4)
    assert msg["root_position"] == [0.0, 0.9, 1.0] and msg["score"] == 1.5


def test_a_slow_client_gets_only_the_newest_message() -> None:
    async def run() -> tuple[list, list, int]:
        hub = LatestHub()
        hub.bind(asyncio.get_running_loop())
        fast, slow = hub.subscribe(), hub.subscribe()
        got_fast = []
        for i in range(5):
            hub.publish(f'{{"frame": {i}', float(i))
            await asyncio.sleep(0)  # the loop runs the hand-over
            await fast.event.wait()
            got_fast.append(fast.take())
        got_slow = [slow.take()]
        return got_fast, got_slow, slow.skipped

    got_fast, got_slow, skipped = asyncio.run(run())
    assert [g[0] for g in got_fast] == [f'{{"frame": {i}' for i in range(5)]
    assert got_slow == [('{"frame": 4', 4.0)] and skipped == 4


def test_no_request_during_a_show_builds_routes(tmp_path, monkeypatch) -> None:
    """FastAPI builds a router's route models when a request first passes through it and
    the OpenAPI schema when first asked for; the console makes both at start-up, so that a
    renderer connecting to /ws/pose (or a page opened) mid-show does not hold the GIL while
    the show's thread waits. Without the start-up (a client outside `with`), the same
    requests do build them."""
    import fastapi.routing

    from app.console.console import Console
    from app.console.settings import Settings
    from tests.console_env import console_client

    real = fastapi.routing.create_model_field
    built: list[str] = []

    def counting(*args, **kwargs):
        built.append(str(kwargs.get("name", args[0] if args else "")))
        return real(*args, **kwargs)

    def requests(client) -> None:
        assert client.get("/api/health").status_code == 200
        assert client.get("/api/profiles").status_code == 200
        assert client.get("/openapi.json").status_code == 200
        with client.websocket_connect("/ws/pose"):
            pass

    console = Console(Settings(data_dir=tmp_path / "data", no_token=True))
    try:
        with console_client(console) as client:  # start-up (the lifespan) runs
            monkeypatch.setattr(fastapi.routing, "create_model_field", counting)
            requests(client)
            assert built == []
        monkeypatch.setattr(fastapi.routing, "create_model_field", real)
        cold = console_client(Console(Settings(data_dir=tmp_path / "cold", no_token=True)))
        monkeypatch.setattr(fastapi.routing, "create_model_field", counting)
        requests(cold)
        assert built, "the check would not see routes built on a request"
    finally:
        console.close()
