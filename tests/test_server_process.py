"""`vfs serve` as a process: a kill -9 during a show loses at most the last second of motion;
and the dashboard in real headless Chromium (start a show, see overlays and poses, stop)."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import pytest
from websockets.sync.client import connect

from app.console.store import Store
from estimator.bvh import read_bvh
from tests.conftest import needs_gl
from tests.console_env import ServerProcess, Stage

pytestmark = needs_gl
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
SCREENSHOTS = Path(os.environ.get("VFS_SCREENSHOT_DIR", "/tmp/vfs-screenshots"))
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]  # fmt: skip


@pytest.fixture(scope="module")
def stage(console_stage: Stage) -> Stage:
    return console_stage


def test_kill_9_loses_at_most_the_last_second(tmp_path: Path, stage: Stage) -> None:
    data = tmp_path / "data"
    store = Store(data / "vfs.sqlite")
    stage.register(store)
    store.close()
    server = ServerProcess(data).start()
    try:
        show = server.client.post("/api/shows", json=stage.show_spec(loop=True)).json()
        assert server.client.post(f"/api/shows/{show['id']}/start").status_code == 200
        last_frame, last_capture = -1, 0.0
        with connect(f"ws://127.0.0.1:{server.port}/ws/pose", additional_headers=server.ws_headers) as ws:
            deadline = time.time() + 60
            while time.time() < deadline:
                msg = json.loads(ws.recv(timeout=30))
                if msg["type"] == "frame":
                    last_frame, last_capture = msg["frame"], msg["capture_ts"]
                    if last_frame >= 150:
                        break
            server.kill()  # SIGKILL right after a frame went out
        assert last_frame >= 150
    finally:
        server.kill()

    server = ServerProcess(data).start()
    try:
        rec = server.client.get(f"/api/shows/{show['id']}").json()
        assert rec["state"] == "interrupted"
        lines = server.client.get(f"/api/shows/{show['id']}/motion.jsonl").text.splitlines()
        seqs = [json.loads(line)["seq"] for line in lines]
        assert seqs == list(range(len(seqs))), "stored motion has gaps"
        # `seq` counts processed frame sets; capture times say how much motion is lost.
        last = json.loads(lines[-1])
        lost_s = last_capture - last["capture_ts"]
        assert 0.0 <= lost_s <= 1.0, f"lost {lost_s:.2f} s of motion (the last stored frame set is seq {seqs[-1]})"
        assert server.client.get(f"/api/shows/{show['id']}/motion.bvh").status_code == 200
    finally:
        server.stop()


@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (make test installs it as root)")
def test_dashboard_in_headless_chromium(tmp_path: Path, stage: Stage) -> None:
    from playwright.sync_api import sync_playwright

    data = tmp_path / "data"
    store = Store(data / "vfs.sqlite")
    stage.register(store)
    show_id = store.create_show("browser", stage.show_spec(loop=True))
    store.close()
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    server = ServerProcess(data, viewer=True).start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(server.page_url("/"))
            page.wait_for_function(f"document.querySelector('#show-select').value === '{show_id}'", timeout=15000)
            page.click("#start")
            # Warm start: a progress bar with the step while starting, gone once it runs.
            page.wait_for_selector("#starting:not([hidden])", timeout=10000)
            assert "%" in (page.text_content("#st-step") or "")
            page.screenshot(path=str(SCREENSHOTS / "dashboard_starting.png"))
            page.wait_for_function("document.querySelector('#st-state').textContent === 'running'", timeout=60000)
            page.wait_for_selector("#starting", state="hidden", timeout=10000)
            page.wait_for_selector("#cameras img[data-loaded='1']", timeout=30000)
            page.wait_for_function("Number(document.querySelector('#ws-count').textContent) > 20", timeout=30000)
            page.wait_for_function(
                "document.querySelectorAll('#cameras img[data-loaded=\"1\"]').length === 2", timeout=15000
            )
            page.wait_for_timeout(3000)  # let the status panel catch up before looking
            assert page.text_content("#st-state") == "running"
            assert "31 joints" in (page.text_content("#ws-skeleton") or "")
            states = page.locator("#cameras .state").all_text_contents()
            assert set(states) <= {"tracking", "searching"} and len(states) == 2
            page.screenshot(path=str(SCREENSHOTS / "dashboard.png"), full_page=True)
            viewer = page.get_attribute("#viewer-link", "href")
            assert viewer == f"/viewer/?access_token={server.token}"
            assert "run 1" in (page.text_content("#ws-take") or "")
            page.click("#stop")
            page.wait_for_function("document.querySelector('#st-state').textContent === 'stopped'", timeout=15000)
            # Nothing stale after Stop: no rate from old messages, the idle pill not green.
            page.wait_for_function("document.querySelector('#ws-rate').textContent === '–'", timeout=10000)
            # Its last message leaves the 3 s window at most a refresh (0.5 s) after the rate's second-last.
            page.wait_for_function(
                "document.querySelector('#ws-state').textContent === 'open, no frames (no show running)'", timeout=5000
            )
            page.wait_for_function("document.querySelector('#health').textContent === 'idle'", timeout=10000)
            assert page.get_attribute("#health", "class") == "pill"
            # Run again: the same settings, as the next take.
            assert page.text_content("#start") == "Run again" and not page.is_disabled("#start")
            page.click("#start")
            page.wait_for_function(
                "(document.querySelector('#ws-take').textContent || '').includes('run 2')", timeout=60000
            )
            page.wait_for_function("document.querySelector('#st-state').textContent === 'running'", timeout=15000)
            page.wait_for_function(
                "document.querySelector('#ws-state').textContent === 'open, receiving'", timeout=30000
            )
            page.screenshot(path=str(SCREENSHOTS / "dashboard_run_again.png"), full_page=True)
            page.click("#stop")
            page.wait_for_function("document.querySelector('#st-state').textContent === 'stopped'", timeout=15000)
            # Export from the browser: one take, a time range, 30 fps, centimetres.
            page.click("#export summary")
            page.wait_for_function("document.querySelectorAll('#ex-take option').length >= 2", timeout=10000)
            spans = server.client.get(f"/api/shows/{show_id}/takes").json()
            longest = max(spans, key=lambda s: s["end_s"] - s["start_s"])
            page.select_option("#ex-take", str(longest["take"]))
            page.fill("#ex-start", f"{longest['start_s']:.2f}")
            page.fill("#ex-end", f"{longest['start_s'] + 0.5:.2f}")
            page.fill("#ex-fps", "30")
            page.select_option("#ex-unit", "cm")
            page.wait_for_function("document.querySelector('#health').textContent === 'idle'", timeout=10000)
            page.wait_for_function("document.querySelector('#ws-rate').textContent === '–'", timeout=10000)
            page.screenshot(path=str(SCREENSHOTS / "dashboard_export.png"), full_page=True)
            with page.expect_download() as got:
                page.click("#ex-bvh")
            assert got.value.suggested_filename.startswith(f"show{show_id}-take{longest['take']}-")
            got.value.save_as(tmp_path / "export.bvh")
            with page.expect_download() as got:
                page.click("#ex-jsonl")
            got.value.save_as(tmp_path / "export.jsonl")

            view = browser.new_page(viewport={"width": 1200, "height": 800})
            view.goto(server.url + viewer)
            assert view.url == server.url + "/viewer/"  # the token set a cookie and left the address bar
            view.wait_for_timeout(6000)  # the viser client builds its scene through the console's relay
            view.screenshot(path=str(SCREENSHOTS / "viewer.png"))
            assert view.locator("canvas").count() >= 1
            browser.close()
        show = server.client.get(f"/api/shows/{show_id}").json()
        assert show["state"] == "stopped" and show["frames"] > 20 and show["stats"]["runs"] == 2
        bvh = read_bvh(tmp_path / "export.bvh", unit=0.01)
        assert abs(bvh.frame_time - 1 / 30) < 1e-6 and 2 <= bvh.num_frames <= 16
        assert 0.3 < abs(bvh.offsets[:, 1]).max() * 0.01 < 0.6  # a leg bone of some 40 cm, written in cm
        rows = [json.loads(line) for line in (tmp_path / "export.jsonl").read_text().splitlines()]
        lo = round(longest["start_s"], 2)
        assert rows and all(r["take"] == longest["take"] and lo - 1e-6 <= r["t"] <= lo + 0.5 + 1e-6 for r in rows)
    finally:
        server.stop()


@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (make test installs it as root)")
def test_a_camera_named_with_html_shows_as_text_and_runs_nothing(tmp_path: Path, stage: Stage) -> None:
    """Server strings reach the dashboard as text: a camera named `<img src=x onerror=...>`
    is shown with its name as written, and its markup never runs."""
    from playwright.sync_api import sync_playwright

    name = '<img src=x onerror="window.__xss = 1">'
    data = tmp_path / "data"
    store = Store(data / "vfs.sqlite")
    stage.register(store)
    cams = stage.cameras.to_dict()
    cams["cameras"][0]["name"] = name
    for area in cams["areas"]:
        area["cameras"] = [name if c == "cam0" else c for c in area["cameras"]]
    store.put_camera_set("html", cams)
    spec = stage.show_spec(loop=True) | {"camera_set": "html", "profile": "paper"}
    spec["source"]["paths"] = {name if k == "cam0" else k: v for k, v in spec["source"]["paths"].items()}
    show_id = store.create_show("html", spec)
    store.close()
    server = ServerProcess(data).start()
    try:
        assert server.client.post(f"/api/shows/{show_id}/start").status_code == 200
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(server.page_url("/"))
            page.wait_for_function("document.querySelectorAll('#cameras figure').length === 2", timeout=30000)
            page.wait_for_timeout(1500)  # images and status refresh a few times
            names = page.locator("#cameras .name").all_text_contents()
            assert name in names
            assert page.evaluate("window.__xss") is None, "the camera's name ran as markup"
            assert page.locator("#cameras figure img").count() == 2  # no image but the two overlays
            browser.close()
    finally:
        server.stop()


@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (make test installs it as root)")
def test_a_throttled_camera_raises_an_alarm_on_the_dashboard(tmp_path: Path, stage: Stage) -> None:
    """cam1 throttled to 50 of its 100 fps (a fault drill): the health panel plots the show
    and turns red with the line that says what to check; the alarm is stored with the show."""
    from playwright.sync_api import sync_playwright

    data = tmp_path / "data"
    store = Store(data / "vfs.sqlite")
    stage.register(store)
    # The paper's profile keeps the estimator light, so the drill's alarm is the throttle's
    # and not the show falling behind on a loaded machine (which raises its own red line).
    spec = stage.show_spec(loop=True) | {"profile": "paper"}
    spec["source"]["throttle"] = {"cam1": 50.0}
    show_id = store.create_show("drill", spec)
    store.close()
    server = ServerProcess(data).start()
    try:
        assert server.client.post(f"/api/shows/{show_id}/start").status_code == 200
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 1400})
            page.goto(server.page_url("/"))
            cam1 = "#alarms li.red:has-text('cam1 delivers')"
            page.wait_for_selector(cam1, timeout=60000)
            line = page.text_content(cam1) or ""
            assert line.startswith("cam1 delivers") and "of 100 fps: check its cable" in line, line
            assert page.get_attribute(".plot[data-panel='rate']", "class") == "plot red"
            assert page.locator("#plot-rate canvas").count() == 1 and page.locator("#plot-score canvas").count() == 1
            page.locator("#health-panel").screenshot(path=str(SCREENSHOTS / "dashboard_alarm.png"))
            browser.close()
        live = server.client.get(f"/api/shows/{show_id}").json()["live"]
        assert any(a["key"] == "rate:cam1" for a in live["alarms"])
        server.client.post(f"/api/shows/{show_id}/stop")
        stored = server.client.get(f"/api/shows/{show_id}").json()["stats"]["alarms"]
        assert any(e["event"] == "raised" and e["key"] == "rate:cam1" and e["level"] == "red" for e in stored)
    finally:
        server.stop()
