"""The "your own stage" page (/setup) end to end in real headless Chromium (issue 31): the
demo stage's footage uploaded through the page (a file that is no video refused first, with
the camera named), the empty stage shown, a body previewed from the sliders, the coverage
checked, a body fitted to the footage, then a show made from the choices, which runs."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.console.store import Store
from tests.conftest import needs_gl
from tests.console_env import ServerProcess, Stage
from tests.test_server_process import ARGS, CHROMIUM, SCREENSHOTS

pytestmark = [needs_gl, pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed")]


def test_your_own_stage_step_by_step(tmp_path: Path, console_stage: Stage) -> None:
    from playwright.sync_api import sync_playwright

    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    data = tmp_path / "data"
    store = Store(data / "vfs.sqlite")
    console_stage.register(store)
    store.close()
    videos = sorted(console_stage.footage.glob("*.mkv"))
    assert {p.name for p in videos} >= {"cam0.mkv", "cam1.mkv"}
    not_video = tmp_path / "bad" / "cam0.mkv"
    not_video.parent.mkdir()
    not_video.write_text("not a video")
    from estimator.body import Body
    from estimator.bvh import motion_from_rotations, write_bvh
    from tests.test_coverage import sweep

    stage_body = Body.load(console_stage.body_path)
    m = sweep(stage_body, "LeftForeArm", 0.0)
    recording = tmp_path / "arm.bvh"
    write_bvh(motion_from_rotations(stage_body.skeleton, m.local_rotations, m.root_positions, m.frame_time), recording)
    server = ServerProcess(data).start()

    def checked(step: str) -> str:
        return f"document.querySelector('#ok-{step}').textContent.startsWith('✓')"

    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1300, "height": 1600})
            page.goto(server.page_url("/setup"))
            page.wait_for_function(checked("cameras"), timeout=15000)
            # A file that is no video: refused when it is uploaded, naming the camera; nothing kept.
            page.set_input_files("#footage-files", [str(not_video), str(console_stage.footage / "cam1.mkv")])
            page.click("#footage-upload")
            page.wait_for_selector("#ok-source.bad", timeout=30000)
            assert (page.text_content("#ok-source") or "").startswith("422: camera cam0: ")
            assert not (data / "footage" / "rehearsal").exists()
            page.set_input_files("#footage-files", [str(v) for v in videos])
            page.click("#footage-upload")
            page.wait_for_function(checked("source"), timeout=60000)
            assert page.locator("#snapshots img").count() == 2
            page.click("#background-go")
            page.wait_for_function(
                "document.querySelector('#ok-background').textContent.startsWith('✓')", timeout=30000
            )
            assert page.locator("#backgrounds img").count() == 2
            assert page.is_disabled("#start")  # body and dictionary still to choose
            page.fill("#slider-height", "0.8")
            page.dispatch_event("#slider-height", "input")
            page.wait_for_selector("#body-preview[data-loaded='1']", timeout=120000)
            page.select_option("#body", "test")
            page.click("#body-use")
            page.select_option("#dictionary", "test")
            page.click("#dictionary-use")
            # The dictionary's coverage of a recording: a table and a histogram.
            page.set_input_files("#cov-files", [str(recording)])
            page.click("#cov-check")
            page.wait_for_selector("#cov-table:not([hidden])", timeout=30000)
            assert "arm.bvh" in (page.text_content("#cov-table") or "")
            assert page.get_attribute("#cov-histogram", "src").startswith("data:image/png;base64,")  # type: ignore[union-attr]
            # The body fitted to the footage's first seconds: a job, its sliders listed, the
            # new body chosen for the show.
            page.fill("#fit-seconds", "1.5")
            page.fill("#fit-name", "fitted")
            page.click("#fit-go")
            page.wait_for_function("document.querySelector('#ok-body').textContent === '✓ fitted'", timeout=240000)
            assert page.locator("#fit-result li").count() == 7  # the fit's scores, then six sliders
            assert "not tell" in (page.text_content("#fit-result") or "")
            page.select_option("#profile", "paper")
            assert not page.is_disabled("#start")
            page.click("#start")
            page.wait_for_function("document.querySelector('#ok-start').textContent.includes('started')", timeout=60000)
            page.screenshot(path=str(SCREENSHOTS / "setup_wizard.png"), full_page=True)
            browser.close()
        (show,) = server.client.get("/api/shows").json()
        assert show["state"] in ("starting", "running") and show["config"]["profile"] == "paper"
        assert show["config"]["body"] == "fitted"
        paths = show["config"]["source"]["paths"]
        assert all(Path(p).parent == data / "footage" / "rehearsal" for p in paths.values()), paths
        assert show["config"]["source"]["backgrounds"].keys() == paths.keys()  # the empty stage uploaded with it
        server.client.post(f"/api/shows/{show['id']}/stop")
    finally:
        server.stop()
