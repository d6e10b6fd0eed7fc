"""/ws/pose: the hello message, then one message per estimated frame, each take announced
(docs/stream.md)."""

from __future__ import annotations

import asyncio
import contextlib
import logging

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from app.console.api.deps import websocket_token_ok
from app.console.console import Console
from app.console.guard import POLICY_VIOLATION
from app.console.pose_hub import ClientSlot, with_send_ts

log = logging.getLogger(__name__)
router = APIRouter(tags=["stream"])


async def _write(
    ws: WebSocket, console: Console, slot: ClientSlot, hello_sent: str | None, take_sent: str | None
) -> None:
    while True:
        await slot.event.wait()
        item = slot.take()
        if item is None:
            continue
        prefix, capture_ts = item
        hello = console.hub.hello
        if hello is not None and hello is not hello_sent:  # a new show: describe its skeleton first
            await ws.send_text(hello)
            hello_sent = hello
        take = console.hub.take
        if take is not None and take is not take_sent:  # a new take begins before this frame
            await ws.send_text(take)
            take_sent = take
        text, sent_ts = with_send_ts(prefix)
        await ws.send_text(text)
        slot.sent += 1
        console.hub.capture_to_send.append(sent_ts - capture_ts)


@router.websocket("/ws/pose")
async def pose_stream(ws: WebSocket) -> None:
    """Joint angles of every estimated frame. Slow clients get the newest message only."""
    if not websocket_token_ok(ws):  # accepted, then closed: a browser sees the code and the reason
        await ws.accept()
        await ws.close(
            code=POLICY_VIOLATION, reason="this console requires its token (Authorization: Bearer, or ?access_token=)"
        )
        return
    await ws.accept()
    console: Console = ws.app.state.console
    slot = console.hub.subscribe()
    hello, take = console.hub.hello, console.hub.take
    for message in (hello, take):
        if message is not None:
            await ws.send_text(message)
    writer = asyncio.create_task(_write(ws, console, slot, hello, take))
    try:
        while True:  # clients send nothing; reading notices when they leave
            await ws.receive_text()
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        console.hub.unsubscribe(slot)
        writer.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await writer
