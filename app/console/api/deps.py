"""Shared request dependencies: the console, and the bearer-token check."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request, WebSocket, status

from app.console.console import Console
from app.console.guard import SAFE_METHODS


def get_console(request: Request) -> Console:
    console: Console = request.app.state.console
    return console


def token_ok(expected: str | None, authorization: str | None, query_token: str | None) -> bool:
    """Whether a request carries the configured token: `Authorization: Bearer <token>`, or
    `access_token=<token>` in the query where a browser cannot set headers (pass None for
    `query_token` where the query may not carry it)."""
    if not expected:
        return True
    given = None
    if authorization and authorization.lower().startswith("bearer "):
        given = authorization[7:].strip()
    given = given or query_token
    return given is not None and hmac.compare_digest(given.encode(), expected.encode())


def require_token(request: Request) -> None:
    """The token check of every REST route. The query's `access_token` counts on reads only
    (images, downloads): a URL is logged and shared, a change must carry the header."""
    console = get_console(request)
    query = request.query_params.get("access_token") if request.method in SAFE_METHODS else None
    if not token_ok(console.settings.token, request.headers.get("authorization"), query):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "this console requires its token: send 'Authorization: Bearer <token>' (the token is printed by "
            "`vfs serve` in the dashboard URL and kept in <data_dir>/console-token)",
            headers={"WWW-Authenticate": "Bearer"},
        )


def websocket_token_ok(ws: WebSocket) -> bool:
    console: Console = ws.app.state.console
    return token_ok(console.settings.token, ws.headers.get("authorization"), ws.query_params.get("access_token"))


ConsoleDep = Annotated[Console, Depends(get_console)]


#: A show's id in a route: a positive 64-bit integer (larger ones are a 422, not a database error).
ShowId = Annotated[int, Path(ge=1, le=2**63 - 1, description="the show's id")]


#: Names of camera sets, bodies and dictionaries: they become file names and appear in pages.
NAME_PATTERN = r"^[A-Za-z0-9_.-]+$"
SetName = Annotated[
    str, Path(min_length=1, max_length=80, pattern=NAME_PATTERN, description="letters, digits, '_', '.', '-'")
]
