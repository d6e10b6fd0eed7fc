"""Uploads that must cost nothing: zip bombs, too many files, bad layouts and bad BVH files
are refused with a 4xx and leave nothing on disk; the server keeps answering during a
large upload."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import pytest

from app.console.console import Console
from app.console.settings import Settings
from tests.console_env import ServerProcess, console_client

BOARD = json.dumps({"kind": "chessboard", "cols": 7, "rows": 4, "square_m": 0.03, "floor_view": "view000"})


def disk_usage(folder: Path) -> tuple[int, int]:
    """Files and bytes under `folder` (what `du` counts), the SQLite files aside."""
    files = [p for p in folder.rglob("*") if p.is_file() and not p.name.startswith("vfs.sqlite")]
    return len(files), sum(p.stat().st_size for p in files)


def zipped(members: dict[str, bytes], method: int = zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", method) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def post_calibration(client, archive: bytes):  # type: ignore[no-untyped-def]
    return client.post(
        "/api/calibrations", data={"camera_set": "rig"}, files={"archive": ("board.zip", archive, "application/zip")}
    )


def test_refused_archives_leave_nothing_on_disk(tmp_path: Path) -> None:
    data = tmp_path / "data"
    console = Console(Settings(data_dir=data, upload_files=20, upload_unpacked_mb=8))
    bomb = zipped({"board.json": BOARD.encode(), "cam0/view000.png": bytes(200 * 2**20)})
    assert len(bomb) < 400_000  # 200 MB of zeros compress to a few hundred kB
    with console_client(Console(Settings(data_dir=data))) as client:  # the default limits
        r = post_calibration(client, bomb)
        assert r.status_code == 413 and "zip bomb" in r.json()["detail"], r.text
        assert disk_usage(data)[0] == 0
    cases = {
        "file and folder": (zipped({"board.json": BOARD.encode(), "cam1": b"x", "cam1/x.png": b"y"}), 422, "both"),
        "unsafe": (zipped({"../evil.png": b"x"}), 422, "unsafe"),
        "too many": (zipped({f"cam0/v{i:03d}.png": b"x" for i in range(21)}), 413, "21 files"),
        "too large": (zipped({"cam0/a.png": os.urandom(9 * 2**20)}, zipfile.ZIP_STORED), 413, "unpacks to"),
        "no board": (zipped({"cam0/view000.png": os.urandom(1000)}), 422, "board.json"),
        "not a zip": (b"this is no zip", 422, "not a zip"),
    }
    with console_client(console) as client:
        before = disk_usage(data)
        for name, (archive, status, words) in cases.items():
            r = post_calibration(client, archive)
            assert r.status_code == status, (name, r.text)
            assert words in r.json()["detail"], (name, r.json())
            assert disk_usage(data) == before, f"{name}: the refused upload left files behind"
        assert client.get("/api/camera-sets").json() == []


def test_refused_bvh_uploads_leave_no_temporary_files(tmp_path: Path) -> None:
    console = Console(Settings(data_dir=tmp_path / "data", upload_files=3))
    temp = Path(tempfile.gettempdir())
    before = set(temp.glob("vfs-bvh-*"))
    with console_client(console) as client:
        console.store.put_asset("body", "b", tmp_path / "missing-body.npz")
        bad = [("files", ("walk.bvh", b"HIERARCHY\nnot a skeleton", "text/plain"))]
        r = client.post("/api/dictionaries", data={"name": "d", "body": "b"}, files=bad)
        assert r.status_code in (404, 422), r.text
        many = [("files", (f"t{i}.bvh", b"x", "text/plain")) for i in range(4)]
        r = client.post("/api/dictionaries", data={"name": "d", "body": "b"}, files=many)
        assert r.status_code == 413 and "at most 3" in r.json()["detail"]
    assert set(temp.glob("vfs-bvh-*")) == before


def test_the_server_answers_during_a_large_upload(tmp_path: Path) -> None:
    """A 150 MB calibration archive is received and unpacked on a worker thread: the event
    loop keeps answering /api/health all the while, each answer in under half the upload's
    time (a blocked loop answers once, after about all of it). The upload is sent by another
    process, so the test's own threads do not share an interpreter with it."""
    archive = tmp_path / "board.zip"
    images = {f"cam{c}/view{v:03d}.png": os.urandom(5 * 2**20) for c in range(2) for v in range(15)}
    archive.write_bytes(zipped(images, zipfile.ZIP_STORED))
    server = ServerProcess(tmp_path / "data").start()
    sender = (
        "import sys, httpx; r = httpx.post(sys.argv[1] + '/api/calibrations', data={'camera_set': 'rig'}, "
        "files={'archive': ('board.zip', open(sys.argv[2], 'rb'), 'application/zip')}, "
        "headers={'Authorization': 'Bearer ' + sys.argv[3]}, timeout=120); print(r.status_code)"
    )
    answers: list[float] = []
    started = time.perf_counter()
    try:
        upload = subprocess.Popen(
            [sys.executable, "-c", sender, server.url, str(archive), str(server.token)],
            stdout=subprocess.PIPE,
            text=True,
        )
        while upload.poll() is None:
            t0 = time.perf_counter()
            assert server.client.get("/api/health").status_code == 200
            answers.append(time.perf_counter() - t0)
            time.sleep(0.02)
        took_s = time.perf_counter() - started
        status = int((upload.stdout.read() if upload.stdout else "0").strip())
    finally:
        server.stop()
    assert status == 422  # unpacked and looked at: no board.json
    assert len(answers) >= 10, "the upload ended before the server could be asked"
    slowest_ms = 1000 * max(answers)
    print(f"/api/health during the {took_s:.1f} s upload: {len(answers)} answers, slowest {slowest_ms:.0f} ms")
    # A loop blocked by the upload would answer once, after about as long as the upload took;
    # measured against the upload itself, not as an absolute time (hosts and their load differ).
    assert slowest_ms < 500 * took_s, f"/api/health took {slowest_ms:.0f} ms of the {took_s:.1f} s upload"
    assert disk_usage(tmp_path / "data")[0] == 1  # the console's token only


@pytest.mark.parametrize("name", ["cam1/x/../../evil", "C:evil", "/etc/x"])
def test_unsafe_member_names(tmp_path: Path, name: str) -> None:
    from app.console.uploads import UploadError, UploadLimits, unpack

    with pytest.raises(UploadError, match="unsafe"):
        unpack(io.BytesIO(zipped({name: b"x"})), tmp_path / "out", UploadLimits(2**20, 2**20, 10))
    assert not (tmp_path / "out").exists()
