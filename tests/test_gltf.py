"""A show exported as glTF 2.0 (app/show_export.py): it passes the Khronos validator, plays
in three.js in headless Chromium with the body in the postures of the estimate, and `vfs
export` writes glb, bvh and jsonl from the console's database."""

from __future__ import annotations

import functools
import http.server
import json
import shutil
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli import app
from app.console.console import Console
from app.console.settings import Settings
from estimator.bvh import read_bvh
from tests.conftest import REPO, needs_gl
from tests.console_env import Stage, console_client
from tests.test_server_process import ARGS, CHROMIUM, SCREENSHOTS

JS = REPO / "tests" / "js"
NODE = shutil.which("node")
MODULES = JS / "node_modules"
needs_js = pytest.mark.skipif(
    NODE is None or not (MODULES / "gltf-validator").is_dir() or not (MODULES / "three").is_dir(),
    reason="node and tests/js/node_modules (gltf-validator, three) are needed: `make js-deps` installs them",
)
pytestmark = needs_gl


@pytest.fixture(scope="module")
def show(console_stage: Stage, tmp_path_factory) -> tuple[Path, int, list[dict]]:
    """A finished show: the stage replayed once, every frame; its data folder, id and records."""
    root = tmp_path_factory.mktemp("gltf_show")
    stage = console_stage
    console = Console(Settings(data_dir=root / "data"))
    stage.register(console.store)
    with console_client(console) as client:
        spec = stage.show_spec(loop=False, every=2) | {"profile": "paper"}
        spec["source"]["lossless"] = True
        sid = client.post("/api/shows", json=spec).json()["id"]
        client.post(f"/api/shows/{sid}/start")
        while client.get(f"/api/shows/{sid}").json()["state"] != "stopped":
            threading.Event().wait(0.2)
        records = [json.loads(x) for x in client.get(f"/api/shows/{sid}/motion.jsonl").text.splitlines()]
        glb = client.get(f"/api/shows/{sid}/motion.glb?raw=true")
        assert glb.status_code == 200 and glb.headers["content-type"] == "model/gltf-binary"
        (root / "show.glb").write_bytes(glb.content)
    return root, sid, records


@needs_js
def test_the_show_glb_passes_the_khronos_validator(show) -> None:
    root, _, _ = show
    out = subprocess.run([str(NODE), str(JS / "validate.mjs"), str(root / "show.glb")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"][:5]
    info = report["info"]
    assert info["animationCount"] == 2 and info["totalVertexCount"] > 1000 and info["hasSkins"]


@needs_js
@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (make test installs it as root)")
def test_the_show_glb_plays_in_three_js_with_the_estimated_postures(show, tmp_path: Path) -> None:
    """three.js (GLTFLoader, AnimationMixer) in headless Chromium: at two times of the first
    take the left hand's world position is the estimate's smoothed one (within 1 cm), the
    two postures differ, and so do the two screenshots."""
    from playwright.sync_api import sync_playwright

    root, _, records = show
    page_dir = tmp_path / "page"
    page_dir.mkdir()
    (page_dir / "show.glb").write_bytes((root / "show.glb").read_bytes())
    (page_dir / "node_modules").symlink_to(JS / "node_modules")
    shutil.copy(JS / "play.html", page_dir / "index.html")
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(page_dir))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    smoothed = [r for r in records if r["smoothed"]["joints"] and r["take"] == 0]
    t0 = smoothed[0]["t"]
    a, b = smoothed[len(smoothed) // 4], smoothed[3 * len(smoothed) // 4]
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=[*ARGS, "--enable-unsafe-swiftshader"])
            page = browser.new_page(viewport={"width": 480, "height": 640})
            page.goto(f"http://127.0.0.1:{server.server_address[1]}/index.html")
            page.wait_for_function("window.ready === true || window.failed", timeout=60000)
            assert page.evaluate("window.failed || null") is None
            hands, shots = [], []
            for k, rec in enumerate((a, b)):
                hands.append(np.array(page.evaluate(f"window.pose({rec['t'] - t0}, 'LeftHand')")))
                path = SCREENSHOTS / f"gltf_{k}.png"
                page.screenshot(path=str(path))
                shots.append(path.read_bytes())
                np.testing.assert_allclose(hands[-1], rec["smoothed"]["joints"]["LeftHand"], atol=0.01)
            browser.close()
    finally:
        server.shutdown()
    assert np.linalg.norm(hands[0] - hands[1]) > 0.05, "the two times show the same posture"
    assert shots[0] != shots[1]


def test_vfs_export_writes_each_format_from_the_database(show, monkeypatch, tmp_path: Path) -> None:
    root, sid, records = show
    monkeypatch.setenv("VFS_DATA_DIR", str(root / "data"))
    runner = CliRunner()
    for fmt in ("glb", "bvh", "jsonl"):
        out = tmp_path / f"show.{fmt}"
        r = runner.invoke(app, ["export", "--show", str(sid), "--format", fmt, "--out", str(out)])
        assert r.exit_code == 0, r.output
        assert out.stat().st_size > 0
    assert len((tmp_path / "show.jsonl").read_text().splitlines()) == len(records)
    smoothed = [r for r in records if r["smoothed"]["rotations"] and r["take"] == 0]
    assert read_bvh(tmp_path / "show.bvh").num_frames == len(smoothed)
    assert (tmp_path / "show.glb").read_bytes()[:4] == b"glTF"
    r = runner.invoke(app, ["export", "--show", "999", "--out", str(tmp_path / "x.glb")])
    assert r.exit_code == 2 and "no such show" in r.output and not (tmp_path / "x.glb").exists()
    r = runner.invoke(app, ["export", "--show", str(sid), "--format", "fbx"])
    assert r.exit_code == 2 and "choose glb, bvh or jsonl" in r.output
    args = ["export", "--show", str(sid), "--format", "bvh", "--take", "7", "--out", str(tmp_path / "y")]
    r = runner.invoke(app, args)
    assert r.exit_code == 2 and "take 7 is not one" in r.output and not (tmp_path / "y").exists()
