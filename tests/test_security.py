"""Who may control the console: Host and Origin checks, the token on the 3D view, and a
cross-origin page in real Chromium that can neither stop a show nor read the stream."""

from __future__ import annotations

import http.server
import shutil
import threading
import time
from pathlib import Path

import pytest
from starlette.websockets import WebSocketDisconnect

from app.console.console import Console
from app.console.settings import Settings
from tests.conftest import needs_gl
from tests.console_env import ServerProcess, Stage, console_client, free_port

pytestmark = needs_gl
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]
EVIL = "http://evil.example"


@pytest.fixture(scope="module")
def stage(console_stage: Stage) -> Stage:
    return console_stage


def test_foreign_hosts_and_origins_are_refused(tmp_path: Path, stage: Stage) -> None:
    """Without a token (the loopback opt-out): a DNS-rebinding name is a 421 everywhere; a
    state change or a websocket from another origin is refused; the console's own pages and
    clients that send no Origin (curl, receivers) pass."""
    console = Console(Settings(data_dir=tmp_path / "data"))
    stage.register(console.store)
    with console_client(console) as client:
        r = client.get("/api/shows", headers={"Host": "rebind.evil.example:8000"})
        assert r.status_code == 421 and "VFS_ALLOWED_HOSTS" in r.json()["detail"]
        assert client.get("/api/health", headers={"Host": "127.0.0.1:8000"}).status_code == 200
        show = client.post("/api/shows", json=stage.show_spec(loop=True)).json()
        assert client.post(f"/api/shows/{show['id']}/start").status_code == 200
        for headers in ({"Origin": EVIL}, {"Origin": "null"}, {"Sec-Fetch-Site": "cross-site"}):
            r = client.post(f"/api/shows/{show['id']}/stop", headers=headers, content=b"x=1")
            assert r.status_code == 403, headers
        assert client.get(f"/api/shows/{show['id']}").json()["state"] in ("starting", "running")
        with client.websocket_connect("/ws/pose", headers={"Origin": EVIL}) as ws:
            with pytest.raises(WebSocketDisconnect) as closed:
                ws.receive_text()
            assert closed.value.code == 1008 and "evil.example" in closed.value.reason
        with client.websocket_connect("/ws/pose", headers={"Origin": "http://testserver"}) as ws:
            assert ws.receive_text()  # the hello or a frame: the console's own page may read
        r = client.post(f"/api/shows/{show['id']}/stop", headers={"Origin": "http://testserver"})
        assert r.status_code == 200


def test_the_3d_view_needs_the_token(tmp_path: Path) -> None:
    token = "viewer-token-0123456789"
    console = Console(Settings(data_dir=tmp_path / "data", token=token), viewer_port=free_port())
    with console_client(console) as client:
        assert client.get("/viewer/").status_code == 401
        assert client.get("/viewer/?access_token=wrong-wrong-wrong-wrong").status_code == 401
        r = client.get(f"/viewer/?access_token={token}", follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/viewer/"
        assert "httponly" in r.headers["set-cookie"].lower() and "samesite=strict" in r.headers["set-cookie"].lower()
        page = client.get("/viewer/")  # the cookie now
        assert page.status_code == 200 and "<html" in page.text.lower()
        client.cookies.clear()
        with client.websocket_connect("/viewer") as ws:
            with pytest.raises(WebSocketDisconnect) as closed:
                ws.receive_bytes()
            assert closed.value.code == 1008
    assert console.viewer is not None
    assert console.viewer.server.get_host() == "127.0.0.1"  # viser itself listens on loopback only


class _Page(http.server.BaseHTTPRequestHandler):
    """Another site's page: on load it POSTs a form to the console's stop route and opens its
    websocket, recording in the page what came of each."""

    html = b""

    def do_GET(self) -> None:
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.end_headers()
        self.wfile.write(self.html)

    def log_message(self, *args: object) -> None:
        pass


@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (make test installs it as root)")
def test_a_cross_origin_page_cannot_stop_a_show_or_read_the_stream(tmp_path: Path, stage: Stage) -> None:
    from playwright.sync_api import sync_playwright

    from app.console.store import Store

    data = tmp_path / "data"
    store = Store(data / "vfs.sqlite")
    stage.register(store)
    show_id = store.create_show("target", stage.show_spec(loop=True))
    store.close()
    server = ServerProcess(data, no_token=True).start()  # the riskiest set-up: no token at all
    evil_port = free_port()
    _Page.html = f"""<!doctype html><html><body>
<form id="f" method="POST" action="{server.url}/api/shows/{show_id}/stop" enctype="text/plain" target="sink">
<input name="x" value="1"></form><iframe name="sink"></iframe>
<script>
window.result = {{ws: "pending"}};
const ws = new WebSocket("ws://127.0.0.1:{server.port}/ws/pose");
ws.onmessage = (e) => {{ window.result.ws = "read: " + e.data.slice(0, 40); }};
ws.onclose = (e) => {{ if (window.result.ws === "pending") window.result.ws = "closed " + e.code; }};
document.getElementById("f").submit();
</script></body></html>""".encode()
    httpd = http.server.HTTPServer(("127.0.0.1", evil_port), _Page)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        assert server.client.post(f"/api/shows/{show_id}/start").status_code == 200
        deadline = time.time() + 90
        while server.client.get(f"/api/shows/{show_id}").json()["state"] != "running" and time.time() < deadline:
            time.sleep(0.2)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page()
            answers: list[tuple[str, int]] = []
            page.on("response", lambda r: answers.append((r.url, r.status)))
            page.goto(f"http://127.0.0.1:{evil_port}/")
            page.wait_for_function("window.result.ws !== 'pending'", timeout=15000)
            assert page.evaluate("window.result.ws") == "closed 1008"
            page.wait_for_timeout(1000)  # the form's POST has been answered by now
            browser.close()
        assert (f"{server.url}/api/shows/{show_id}/stop", 403) in answers, answers
        time.sleep(0.5)
        assert server.client.get(f"/api/shows/{show_id}").json()["state"] == "running"
    finally:
        httpd.shutdown()
        server.stop()


def test_sources_are_limited_to_what_the_operator_allows(tmp_path: Path, stage: Stage) -> None:
    console = Console(Settings(data_dir=tmp_path / "data"))
    stage.register(console.store)
    spec = stage.show_spec(loop=True)
    with console_client(console) as client:
        outside = spec | {"source": spec["source"] | {"paths": dict.fromkeys(spec["source"]["paths"], "/etc/passwd")}}
        r = client.post("/api/shows", json=outside)
        assert r.status_code == 422 and "VFS_SOURCE_ROOTS" in r.json()["detail"], r.text
        for url in ("http://169.254.169.254/latest/meta-data", "file:///etc/passwd", "rtsp://10.0.0.1/cam"):
            live = spec | {"source": {"kind": "live", "devices": dict.fromkeys(spec["source"]["paths"], url)}}
            r = client.post("/api/shows", json=live)
            assert r.status_code == 422 and "VFS_LIVE_SOURCES" in r.json()["detail"], r.text
        assert client.get("/api/shows").json() == []


def test_a_live_camera_that_never_answers_blocks_nothing(tmp_path: Path, stage: Stage) -> None:
    """A listed stream URL whose server accepts and never answers: the show is refused at
    create (its sources are tried then) within the open timeout with a 422 naming the
    cameras, nothing is stored, and meanwhile the console answers."""
    import socket

    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(8)
    url = f"http://127.0.0.1:{listener.getsockname()[1]}/stream.mjpg"
    console = Console(Settings(data_dir=tmp_path / "data", live_sources=url))
    stage.register(console.store)
    spec = stage.show_spec(loop=True)
    spec["source"] = {"kind": "live", "devices": dict.fromkeys(spec["source"]["paths"], url)}
    with console_client(console) as client:
        answer: dict[str, object] = {}
        creator = threading.Thread(target=lambda: answer.update(r=client.post("/api/shows", json=spec)))
        t0 = time.perf_counter()
        creator.start()
        time.sleep(0.5)
        slowest = 0.0
        while creator.is_alive() and time.perf_counter() - t0 < 30:
            t1 = time.perf_counter()
            assert client.get("/api/shows").status_code == 200
            slowest = max(slowest, time.perf_counter() - t1)
            time.sleep(0.2)
        creator.join()
        took = time.perf_counter() - t0
        assert client.get("/api/shows").json() == []
    listener.close()
    r = answer["r"]
    body = r.json()  # type: ignore[attr-defined]
    assert r.status_code == 422 and "cannot open live camera" in body["detail"], body  # type: ignore[attr-defined]
    assert body["field"] == "source.devices" and all(f"camera {n}" in body["detail"] for n in spec["source"]["devices"])
    print(f"create refused after {took:.1f} s; the slowest answer meanwhile {1000 * slowest:.0f} ms")
    assert took < 20 and slowest < 1.0


def test_answers_do_not_show_the_servers_paths(tmp_path: Path, stage: Stage) -> None:
    console = Console(Settings(data_dir=tmp_path / "data"))
    stage.register(console.store)
    console.store.put_asset("body", "gone", tmp_path / "secret-folder" / "body.npz")
    with console_client(console) as client:
        r = client.post("/api/shows", json=stage.show_spec(loop=True) | {"body": "gone"})
        assert r.status_code == 422 and "cannot be read" in r.json()["detail"], r.text
        assert "secret-folder" not in r.text and str(tmp_path) not in r.text


def test_absurd_numbers_are_a_422(tmp_path: Path, stage: Stage) -> None:
    """Found by probing and by schemathesis: each was a 500 or was accepted."""
    console = Console(Settings(data_dir=tmp_path / "data"))
    stage.register(console.store)
    with console_client(console) as client:
        show = client.post("/api/shows", json=stage.show_spec(loop=False)).json()
        for url in ("/api/shows/99999999999999999999", f"/api/shows/{show['id']}/motion.bvh?take={2**64 + 1}"):
            r = client.get(url)
            assert r.status_code == 422 and r.json()["field"], (url, r.text)
        check = {"areas": [], "stage_x": [0, 3], "stage_z": [0, False]}
        r = client.post("/api/camera-sets/test/areas/check", json=check)
        assert r.status_code == 422 and r.json()["field"].startswith("stage_z"), r.text
        r = client.post(
            "/api/shows",
            content=b'{"start_heading_deg": NaN}',
            headers={"Content-Type": "application/json"},
        )
        assert r.status_code == 422 and r.json()["detail"], r.text
        r = client.put("/api/camera-sets/" + "x" * 81, json={})
        assert r.status_code == 422 and r.json()["field"] == "name", r.text
        cams = client.get("/api/camera-sets/test").json()
        for field, value in (("fps", True), ("fps", "100"), ("image_size", [640.5, 480]), ("t", [0, 0, None])):
            bad = cams | {"cameras": [cams["cameras"][0] | {field: value}, *cams["cameras"][1:]]}
            r = client.put("/api/camera-sets/bad", json=bad)
            assert r.status_code == 422 and r.json()["field"].startswith(f"cameras.0.{field}"), (field, r.text)
        spec = stage.show_spec(loop=False) | {"outputs": [{"protocol": "vmc", "host": "127.0.0.1", "port": True}]}
        r = client.post("/api/shows", json=spec)
        assert r.status_code == 422 and r.json()["field"] == "outputs.0.port", r.text
