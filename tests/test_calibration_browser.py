"""The calibration page and the area editor in real headless Chromium (issue 6)."""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli import app
from tests.console_env import ServerProcess
from tests.test_server_process import ARGS, CHROMIUM, SCREENSHOTS

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (make test installs it)")


@pytest.fixture(scope="module")
def board_zip(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("board_zip")
    out = root / "session"
    r = CliRunner().invoke(app, ["synth-board", "--out", str(out), "--pairs", "0", "--views", "15", "--floors", "1"])
    assert r.exit_code == 0, r.output
    archive = root / "session.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        for p in sorted(out.rglob("*")):
            if p.is_file() and p.name != "cameras_truth.json":
                zf.write(p, p.relative_to(out))
    return archive


def test_calibrate_then_draw_areas(tmp_path: Path, board_zip: Path) -> None:
    from playwright.sync_api import sync_playwright

    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    server = ServerProcess(tmp_path / "data").start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1300, "height": 1000})
            page.goto(server.page_url("/calibration"))
            page.fill("#cal-set", "stage")
            # A file that is not a zip: refused with the reason, nothing saved.
            bad = tmp_path / "notes.zip"
            bad.write_text("not an archive")
            page.set_input_files("#cal-file", str(bad))
            page.click("#cal-start")
            page.wait_for_selector("#message.error", timeout=10000)
            assert "not a zip archive" in (page.text_content("#message") or "")
            assert server.client.get("/api/camera-sets").json() == []

            page.set_input_files("#cal-file", str(board_zip))
            page.click("#cal-start")
            page.wait_for_function("document.querySelector('#message').textContent.startsWith('saved')", timeout=120000)
            page.wait_for_function("document.querySelectorAll('#cal-detections img').length === 2", timeout=20000)
            rows = page.locator("#cal-cameras > tbody > tr").all_text_contents()
            assert len(rows) == 2 and rows[0].startswith("cam0")
            assert page.locator("#cal-rejected li").count() > 0  # views without the board, with reasons
            assert "cam0-cam1" in (page.text_content("#cal-graph") or "")
            page.screenshot(path=str(SCREENSHOTS / "calibration.png"), full_page=True)

            page.goto(server.page_url("/areas"))
            page.wait_for_function("document.querySelector('#set-select').value === 'stage'", timeout=10000)
            page.fill("#stage-z", "0,2")  # one camera pair: the stage is its 3 m x 2 m
            page.click("#add-area")
            page.click("#check")
            page.wait_for_function("document.querySelector('#message').textContent.length > 0", timeout=10000)
            assert page.text_content("#message") == "the areas are valid", page.locator(
                "#problems li"
            ).all_text_contents()
            # Drag the area's corner far beyond what cam0 sees: the check says so, Save refuses.
            corner = page.evaluate("toPx(areas[0].x_range[1], areas[0].z_range[0])")
            far = page.evaluate("toPx(9.0, -4.0)")
            box = page.locator("#stage-canvas").bounding_box()
            assert box is not None
            sx, sy = box["width"] / 900, box["height"] / 560
            page.mouse.move(box["x"] + corner[0] * sx, box["y"] + corner[1] * sy)
            page.mouse.down()
            page.mouse.move(box["x"] + far[0] * sx, box["y"] + far[1] * sy, steps=5)
            page.mouse.up()
            page.click("#save")
            page.wait_for_function("document.querySelector('#message').textContent.startsWith('not saved')")
            problems = page.locator("#problems li").all_text_contents()
            assert any("does not see" in t for t in problems), problems
            page.screenshot(path=str(SCREENSHOTS / "areas_invalid.png"), full_page=True)
            assert server.client.get("/api/camera-sets/stage/areas").json() == []
            # Back to a size both cameras see, and saved.
            page.evaluate("areas[0].x_range = [0, 3]; areas[0].z_range = [0, 2]; renderTable(); draw();")
            page.click("#save")
            page.wait_for_function("document.querySelector('#message').textContent.startsWith('saved')")
            page.screenshot(path=str(SCREENSHOTS / "areas.png"), full_page=True)
            browser.close()
        saved = server.client.get("/api/camera-sets/stage/areas").json()
        assert saved == [{"name": "area0", "cameras": ["cam0", "cam1"], "x_range": [0.0, 3.0], "z_range": [0.0, 2.0]}]
    finally:
        server.stop()
        shutil.rmtree(tmp_path / "data", ignore_errors=True)


def test_lenses_only_from_the_page(tmp_path: Path, board_zip: Path) -> None:
    """Intrinsics alone: the report has each camera's lens and no pose, the lenses download
    as an intrinsics file that `vfs calibrate --intrinsics` reads, and no camera set is made."""
    import json

    from playwright.sync_api import sync_playwright

    from app.calibrate import load_intrinsics

    server = ServerProcess(tmp_path / "data").start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1300, "height": 1000}, accept_downloads=True)
            page.goto(server.page_url("/calibration"))
            page.fill("#cal-set", "workshop")
            page.check("#cal-lenses")
            page.set_input_files("#cal-file", str(board_zip))
            page.click("#cal-start")
            page.wait_for_function("document.querySelector('#message').textContent.startsWith('saved')", timeout=120000)
            assert page.text_content("#message") == "saved lenses workshop"
            page.wait_for_function("document.querySelectorAll('#cal-cameras > tbody > tr').length === 2", timeout=20000)
            rows = page.locator("#cal-cameras > tbody > tr").all()
            assert len(rows) == 2
            cells = rows[0].locator("td").all_text_contents()
            assert cells[0] == "cam0" and cells[5] == "—" and cells[6] == "—"  # a lens, no pose
            with page.expect_download() as got:
                page.click("#cal-download")
            saved = tmp_path / "workshop.json"
            got.value.save_as(saved)
            page.screenshot(path=str(SCREENSHOTS / "calibration_lenses.png"), full_page=True)
            browser.close()
        lenses = load_intrinsics(saved)
        assert set(lenses) == {"cam0", "cam1"} and json.loads(saved.read_text())["kind"] == "vfs-intrinsics"
        assert server.client.get("/api/camera-sets").json() == []
    finally:
        server.stop()


def test_a_rig_imported_from_the_page(tmp_path: Path) -> None:
    """An aniposelib TOML in millimetres: refused as metres with the reason, imported as
    millimetres, then offered for download in both formats; a Qualisys export as it comes."""
    from playwright.sync_api import sync_playwright

    from estimator.camera import CameraSet
    from estimator.synth.stage import StageSpec, build_rig
    from tests.test_camera_files import ANIPOSE, qca_text

    toml = tmp_path / "calibration.toml"
    toml.write_text(ANIPOSE)
    qtm_rig = CameraSet(build_rig(StageSpec(pairs=(0,))).cameras, ())
    qca = tmp_path / "studio.qca.txt"
    qca.write_text(qca_text(qtm_rig))
    server = ServerProcess(tmp_path / "data").start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1300, "height": 1000}, accept_downloads=True)
            page.goto(server.page_url("/calibration"))
            page.fill("#imp-set", "rig")
            page.set_input_files("#imp-file", str(toml))
            page.click("#imp-start")
            page.wait_for_selector("#imp-message.error", timeout=10000)
            assert "millimetres" in (page.text_content("#imp-message") or "")
            assert server.client.get("/api/camera-sets").json() == []
            page.select_option("#imp-unit", "mm")
            page.click("#imp-start")
            page.wait_for_function("document.querySelector('#imp-message').textContent.startsWith('imported')")
            assert page.text_content("#imp-message") == "imported camera set rig: A, B"
            page.wait_for_selector("#imp-export:not([hidden])", timeout=10000)
            with page.expect_download() as got:
                page.click("#imp-toml")
            got.value.save_as(tmp_path / "rig.toml")
            page.fill("#imp-set", "qtm")
            page.set_input_files("#imp-file", str(qca))
            page.click("#imp-start")
            page.wait_for_function("document.querySelector('#imp-message').textContent.includes('set qtm')")
            assert page.text_content("#imp-message") == f"imported camera set qtm: {', '.join(qtm_rig.names)}"
            page.screenshot(path=str(SCREENSHOTS / "calibration_import.png"), full_page=True)
            browser.close()
        from app.camera_files import import_cameras

        again = import_cameras(tmp_path / "rig.toml")
        saved = server.client.get("/api/camera-sets/rig").json()
        assert [c["name"] for c in saved["cameras"]] == ["A", "B"] == list(again.names)
        assert abs(saved["cameras"][0]["t"][2] - 4.2) < 1e-9  # millimetres became metres
        qtm = CameraSet.from_dict(server.client.get("/api/camera-sets/qtm").json())
        for a, b in zip(qtm_rig.cameras, qtm.cameras, strict=True):
            assert np.max(np.abs(a.R - b.R)) < 1e-9 and np.max(np.abs(a.t - b.t)) < 1e-9
    finally:
        server.stop()
