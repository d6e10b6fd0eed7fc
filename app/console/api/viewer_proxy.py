"""/viewer/: the viser 3D view behind the console's token. viser listens on loopback only
and knows no tokens, so the console serves its page and relays its websocket. The page is
opened once with `?access_token=` (the dashboard's link); that sets an HttpOnly cookie for
/viewer, which the page's own websocket then carries."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

import httpx
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from app.console.api.deps import ConsoleDep, token_ok
from app.console.console import Console, ConsoleError
from app.console.guard import POLICY_VIOLATION

router = APIRouter(include_in_schema=False)
COOKIE = "vfs_viewer"
PREFIX = "/viewer"


def viewer_port(console: Console) -> int:
    if console.viewer is None:
        raise ConsoleError(404, "this console runs without the 3D view (vfs serve --no-viewer)")
    return int(console.viewer.port)


@router.get(PREFIX + "/{path:path}")
async def viewer_file(path: str, request: Request, console: ConsoleDep) -> Response:
    """The viser client's files, for a browser holding the token (cookie, or once in the query)."""
    port = viewer_port(console)
    expected = console.settings.token
    query = request.query_params.get("access_token")
    if expected and query is not None:
        if not token_ok(expected, None, query):
            raise ConsoleError(401, "wrong token: open the 3D view from the dashboard's link")
        page = RedirectResponse(request.url.path, status_code=303)  # the token leaves the address bar
        page.set_cookie(COOKIE, query, httponly=True, samesite="strict", path=PREFIX)
        return page
    if not token_ok(expected, None, request.cookies.get(COOKIE)):
        raise ConsoleError(401, "the 3D view needs the console's token: open it from the dashboard's link")
    async with httpx.AsyncClient() as client:
        upstream = await client.get(f"http://127.0.0.1:{port}/{path}", timeout=10)
    kept = {k: v for k, v in upstream.headers.items() if k.lower() in ("content-type", "cache-control")}
    return Response(upstream.content, status_code=upstream.status_code, headers=kept)


async def relay_up(ws: WebSocket, upstream: Any) -> None:
    while True:
        msg = await ws.receive()
        if msg["type"] == "websocket.disconnect":
            return
        await upstream.send(msg["bytes"] if msg.get("bytes") is not None else msg.get("text", ""))


async def relay_down(ws: WebSocket, upstream: Any) -> None:
    async for msg in upstream:
        if isinstance(msg, bytes):
            await ws.send_bytes(msg)
        else:
            await ws.send_text(msg)


@router.websocket(PREFIX)
async def viewer_socket(ws: WebSocket) -> None:
    """The viser client's websocket (it connects to its page's URL), relayed to viser."""
    console: Console = ws.app.state.console
    if console.viewer is None or not token_ok(console.settings.token, None, ws.cookies.get(COOKIE)):
        await ws.accept()
        await ws.close(code=POLICY_VIOLATION, reason="the 3D view needs the console's token")
        return
    wanted = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    async with connect(
        f"ws://127.0.0.1:{console.viewer.port}",
        subprotocols=wanted or None,  # type: ignore[arg-type]
        max_size=None,
        compression=None,
    ) as upstream:
        await ws.accept(subprotocol=upstream.subprotocol)
        tasks = [asyncio.create_task(relay_up(ws, upstream)), asyncio.create_task(relay_down(ws, upstream))]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        except ConnectionClosed:
            pass
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, ConnectionClosed, Exception):
                    await t
    with contextlib.suppress(RuntimeError):
        await ws.close()
