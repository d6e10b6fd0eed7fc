"""Shared request dependencies: the console, and the bearer-token check."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request, WebSocket, status

from app.console.console import Console


def get_console(request: Request) -> Console:
    console: Console = request.app.state.console
    return console


def token_ok(expected: str | None, authorization: str | None, query_token: str | None) -> bool:
    """Whether a request carries the configured token: `Authorization: Bearer <token>`, or
    `access_token=<token>` in the query (browsers cannot set headers on <img> and WebSocket)."""
    if not expected:
        return True
    given = None
    if authorization and authorization.lower().startswith("bearer "):
        given = authorization[7:].strip()
    given = given or query_token
    return given is not None and hmac.compare_digest(given.encode(), expected.encode())


def require_token(request: Request) -> None:
    console = get_console(request)
    if not token_ok(
        console.settings.token, request.headers.get("authorization"), request.query_params.get("access_token")
    ):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "this console requires its token: send 'Authorization: Bearer <VFS_TOKEN>'",
            headers={"WWW-Authenticate": "Bearer"},
        )


def websocket_token_ok(ws: WebSocket) -> bool:
    console: Console = ws.app.state.console
    return token_ok(console.settings.token, ws.headers.get("authorization"), ws.query_params.get("access_token"))


ConsoleDep = Annotated[Console, Depends(get_console)]


#: A show's id in a route: a positive 64-bit integer (larger ones are a 422, not a database error).
ShowId = Annotated[int, Path(ge=1, le=2**63 - 1, description="the show's id")]
