"""`vfs serve`: the FastAPI application (REST API, /ws/pose, the dashboard in web/) and the
viser 3D view on its own port."""

from __future__ import annotations

import asyncio
import importlib.resources
import ipaddress
import logging
from collections.abc import AsyncIterator, Callable, MutableMapping, Sequence
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from app.console.api import assets, calibration, cameras, pose_socket, profiles, shows, stage, viewer_proxy
from app.console.api.models import Health, refusals
from app.console.console import Console, ConsoleError
from app.console.guard import OriginGuard, check_token, console_token
from app.console.outputs import OutputTarget
from app.console.settings import Settings

log = logging.getLogger(__name__)

WEB_DIR = Path(__file__).resolve().parents[2] / "web"
VERSION = "0.1.0"
#: Swagger UI's and ReDoc's files, shipped in the fastapi-offline wheel (swagger-ui under the
#: Apache 2.0 licence, ReDoc under MIT): /docs and /redoc must work at a venue without internet,
#: and FastAPI's own pages load them from a CDN.
DOCS_ASSETS = Path(str(importlib.resources.files("fastapi_offline") / "static"))
#: The docs pages load nothing from elsewhere (their inline start-up scripts and styles, and
#: ReDoc's search worker from a blob, are their own).
DOCS_CSP = (
    "default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data:; worker-src 'self' blob:; connect-src 'self'"
)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def resolve_access(settings: Settings) -> Settings:
    """The settings `vfs serve` runs with: a VFS_TOKEN checked (long enough, no spaces); with
    none, the console's own token (<data_dir>/console-token, generated on first start);
    VFS_NO_TOKEN only on loopback (anyone reaching the port could run shows). A ValueError
    says what to change."""
    if settings.no_token:
        if settings.token:
            raise ValueError("VFS_NO_TOKEN and VFS_TOKEN are both set: unset one of them")
        if not is_loopback(settings.host):
            raise ValueError(
                f"refusing to listen on {settings.host} without a token: unset VFS_NO_TOKEN (the console then "
                "uses its own token), or listen on 127.0.0.1"
            )
        return settings
    if settings.token is not None:
        check_token(settings.token)
        return settings
    return settings.model_copy(update={"token": console_token(settings.data_dir)})


def validation_answer(errors: Sequence[Any]) -> dict[str, Any]:
    """A request that failed validation, in words: `detail` is one sentence naming the first
    bad field, `field` that field's path (`config.search.n_candidates`, `outputs.0.port`),
    `errors` every bad field with its message. The values sent are never echoed (a NaN
    would not even be JSON)."""
    listed = []
    for e in errors:
        where = [str(p) for p in e.get("loc", ())]
        if where and where[0] in ("body", "query", "path", "header"):
            where = where[1:]
        listed.append({"field": ".".join(where) or "(request)", "message": str(e.get("msg", "invalid"))})
    if not listed:
        return {"detail": "the request is invalid", "field": None, "errors": []}
    first = listed[0]
    more = f" (and {len(listed) - 1} more: see errors)" if len(listed) > 1 else ""
    return {"detail": f"{first['field']}: {first['message']}{more}", "field": first["field"], "errors": listed}


def allowed_methods(app: FastAPI, request: Request) -> list[str]:
    """The methods of every route matching the request's path (Starlette names only those of
    the first route of the path in a 405's Allow)."""
    methods: set[str] = set()
    for route in app.router.routes:
        match, _ = route.matches(request.scope)
        if match is not Match.NONE:
            methods |= set(getattr(route, "methods", None) or ())
    return sorted(methods)


async def build_routes_now(app: FastAPI) -> None:
    """Make now what FastAPI makes on the first request that needs it: an included
    router's routes (their parameter and response models) when a request first passes
    through it, and the OpenAPI schema when /docs or /openapi.json is first asked for.
    Either holds the GIL for tens of milliseconds, and during a show that stalls the
    show's thread (a renderer connecting to /ws/pose mid-show delayed every frame set
    behind it). One request that matches no route goes through the routers alone (no
    middleware, nothing answered) and passes every router on its way."""
    app.openapi()
    path = "/__vfs-build-routes__"
    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "GET",
        "scheme": "http",
        "path": path,
        "raw_path": path.encode(),
        "root_path": "",
        "query_string": b"",
        "headers": [],
        "client": ("127.0.0.1", 0),
        "server": ("127.0.0.1", 0),
    }

    async def receive() -> MutableMapping[str, Any]:
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message: MutableMapping[str, Any]) -> None:
        return None  # the 404 goes nowhere

    await app.router(scope, receive, send)


def create_app(console: Console, on_start: Callable[[Console], None] | None = None) -> FastAPI:
    """The application over a console; `on_start` runs once the event loop is up (e.g. to
    start the demo show)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        console.hub.bind(asyncio.get_running_loop())
        await build_routes_now(app)
        if on_start is not None:
            await asyncio.get_running_loop().run_in_executor(None, on_start, console)
        yield
        console.close()

    app = FastAPI(
        title="Virtual fashion show console",
        version=VERSION,
        description="Runs shows (tracking and posture estimation), streams joint angles on /ws/pose "
        "(docs/stream.md), and serves the operator dashboard.",
        lifespan=lifespan,
        docs_url=None,  # served below from the package's own files, not from a CDN
        redoc_url=None,
    )
    app.state.console = console
    app.add_middleware(OriginGuard, allowed_hosts=console.settings.host_names)

    @app.exception_handler(ConsoleError)
    async def _console_error(_: Request, exc: ConsoleError) -> JSONResponse:
        return JSONResponse({"detail": exc.message, "field": exc.field}, status_code=exc.status)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        headers = dict(exc.headers or {})
        if exc.status_code == 405:  # Allow: every method of the path, not only the first route's
            headers["Allow"] = ", ".join(allowed_methods(app, request))
        return JSONResponse({"detail": exc.detail}, status_code=exc.status_code, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _invalid_request(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(validation_answer(exc.errors()), status_code=422)

    @app.get("/api/health", response_model=Health, tags=["health"], responses=refusals())
    def health() -> Health:
        runner = console.runner
        viewer = console.viewer
        return Health(
            version=VERSION,
            show_running=runner.show_id if runner is not None and runner.running else None,
            stream_clients=console.hub.clients,
            viewer_port=None if viewer is None else viewer.port,
        )

    for r in (
        shows.router,
        profiles.router,
        cameras.router,
        assets.router,
        calibration.router,
        stage.router,
        pose_socket.router,
        viewer_proxy.router,
    ):
        app.include_router(r)
    app.mount("/static", StaticFiles(directory=WEB_DIR), name="static")
    add_offline_docs(app)

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(WEB_DIR / "index.html")

    @app.get("/calibration", include_in_schema=False)
    def calibration_page() -> FileResponse:
        return FileResponse(WEB_DIR / "calibration.html")

    @app.get("/setup", include_in_schema=False)
    def setup_page() -> FileResponse:
        return FileResponse(WEB_DIR / "setup.html")

    @app.get("/areas", include_in_schema=False)
    def areas_page() -> FileResponse:
        return FileResponse(WEB_DIR / "areas.html")

    return app


def add_offline_docs(app: FastAPI) -> None:
    """/docs (Swagger UI) and /redoc with their scripts, styles and icon served by the app
    (DOCS_ASSETS), and nothing fetched from elsewhere: no CDN, no web fonts, no validator. The
    pages' Content-Security-Policy keeps the browser on the console: ReDoc's bundle always
    asks its CDN for the logo of its "API docs by Redocly" link (and hides it when that
    fails), which would otherwise wait on a venue's missing or captive internet."""
    app.mount("/docs-assets", StaticFiles(directory=DOCS_ASSETS), name="docs-assets")
    title = f"{app.title} - API"
    openapi_url = app.openapi_url or "/openapi.json"
    redirect = "/docs/oauth2-redirect"

    def local_only(page: HTMLResponse) -> HTMLResponse:
        page.headers["Content-Security-Policy"] = DOCS_CSP
        return page

    @app.get("/docs", include_in_schema=False)
    def swagger_ui() -> HTMLResponse:
        return local_only(
            get_swagger_ui_html(
                openapi_url=openapi_url,
                title=title,
                swagger_js_url="/docs-assets/swagger-ui-bundle.js",
                swagger_css_url="/docs-assets/swagger-ui.css",
                swagger_favicon_url="/docs-assets/favicon.png",
                oauth2_redirect_url=redirect,
                swagger_ui_parameters={"validatorUrl": None},
            )
        )

    @app.get(redirect, include_in_schema=False)
    def swagger_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get("/redoc", include_in_schema=False)
    def redoc() -> HTMLResponse:
        return local_only(
            get_redoc_html(
                openapi_url=openapi_url,
                title=title,
                redoc_js_url="/docs-assets/redoc.standalone.js",
                redoc_favicon_url="/docs-assets/favicon.png",
                with_google_fonts=False,
            )
        )


def serve(
    settings: Settings,
    with_viewer: bool = True,
    on_start: Callable[[Console], None] | None = None,
    outputs: list[OutputTarget] | None = None,
) -> None:
    """Run the console until interrupted (`settings` as `resolve_access` returns them)."""
    import faulthandler
    import signal

    import uvicorn

    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 <pid>` prints every thread's stack
    console = Console(settings, viewer_port=settings.viewer_port if with_viewer else None, outputs=outputs)
    app = create_app(console, on_start)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning", ws_ping_interval=20)
