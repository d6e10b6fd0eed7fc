"""Who may talk to the console: the Host and Origin checks (an ASGI middleware in front of
every route and websocket) and the console's token (generated on first start).

Why both: a token keeps out anyone who does not have it, but without one (the explicit
loopback opt-out) any web page the operator opens could still send the console a form POST
or open its websocket (the browser adds the page's Origin), or reach it through a name that
resolves to 127.0.0.1 (DNS rebinding: a foreign Host). So requests naming a foreign Host are
refused everywhere, and state-changing requests and websockets from another origin are
refused whatever the token.
"""

from __future__ import annotations

import ipaddress
import json
import os
import secrets
import socket
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

#: Methods that only read; every other method (and every websocket) must come from our origin.
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
#: The shortest token accepted: shorter ones (or blanks) are guessable.
MIN_TOKEN_CHARS = 16
#: Websocket close code for a refused client (RFC 6455 "policy violation").
POLICY_VIOLATION = 1008


class TokenError(ValueError):
    """A configured token that would not protect anything (too short, blank, with spaces)."""


def check_token(token: str) -> str:
    """The token if it is usable; else a TokenError saying how to choose one."""
    if token != token.strip() or any(c.isspace() for c in token):
        raise TokenError("VFS_TOKEN holds spaces: use letters, digits and punctuation only")
    if len(token) < MIN_TOKEN_CHARS:
        raise TokenError(
            f"VFS_TOKEN has {len(token)} characters; use at least {MIN_TOKEN_CHARS} "
            "(for example: python -c 'import secrets; print(secrets.token_urlsafe(24))')"
        )
    return token


def console_token(data_dir: Path) -> str:
    """The console's own token: read from <data_dir>/console-token, or generated there on the
    first start (readable by its owner only), so a bookmarked dashboard URL keeps working."""
    path = data_dir / "console-token"
    if path.is_file():
        return check_token(path.read_text().strip())
    data_dir.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(24)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    return token


def known_token(token: str | None, data_dir: Path) -> str | None:
    """The token a local client should send: VFS_TOKEN, else the console's own file if it has
    made one (clients on the console's machine, such as `vfs listen`, then need no setup)."""
    path = data_dir / "console-token"
    if token:
        return token
    return path.read_text().strip() if path.is_file() else None


def host_names() -> frozenset[str]:
    """Names this machine answers to, beside IP literals (always accepted: a rebinding page
    needs a name of its own, never a bare address)."""
    return frozenset({"localhost", socket.gethostname().lower()})  # no DNS lookup: it can stall a start


def split_host(value: str) -> str:
    """`host` of a `host[:port]` or `[v6]:port` Host header, lower case."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1 : value.find("]")] if "]" in value else value
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


def is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


class OriginGuard:
    """ASGI middleware: a request whose Host is not this machine is a 421 (websocket: closed
    with 1008); a state-changing request or websocket whose Origin (or Sec-Fetch-Site) says
    another site sent it is a 403 (websocket: 1008). Clients that send no Origin (curl, the
    Python receivers, a renderer's plugin) are not browsers acting for a page, and pass."""

    def __init__(self, app: ASGIApp, allowed_hosts: Iterable[str] = ()) -> None:
        self.app = app
        self.names = host_names() | {h.strip().lower() for h in allowed_hosts if h.strip()}

    def refusal(self, scope: Scope) -> tuple[int, str] | None:
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        host_header = headers.get("host", "")
        host = split_host(host_header)
        if host and not is_ip(host) and host not in self.names:
            return 421, (
                f"this console does not answer to the name {host!r}; open it by its address, or add the "
                "name to VFS_ALLOWED_HOSTS"
            )
        if scope["type"] == "http" and scope.get("method", "GET") in SAFE_METHODS:
            return None
        origin = headers.get("origin")
        if origin is not None and origin != "null":
            parts = urlsplit(origin)
            if (parts.netloc or "").lower() != host_header.strip().lower():
                return 403, f"refused a request sent by the page at {origin}: only the console's own pages may do that"
        elif origin == "null" or headers.get("sec-fetch-site") == "cross-site":
            return 403, "refused a request sent by another site's page: only the console's own pages may do that"
        return None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        refused = self.refusal(scope)
        if refused is None:
            await self.app(scope, receive, send)
            return
        status, detail = refused
        if scope["type"] == "websocket":
            await receive()  # websocket.connect
            await send({"type": "websocket.accept"})
            await send({"type": "websocket.close", "code": POLICY_VIOLATION, "reason": detail[:120]})
            return
        body = json.dumps({"detail": detail}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
            }
        )
        await send({"type": "http.response.body", "body": body})
