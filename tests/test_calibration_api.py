"""/api/calibrations and the area checks over HTTP (in-process): bad uploads are refused with
the reason and nothing saved; a good session saves a camera set with its report."""

from __future__ import annotations

import io
import json
import time
import zipfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from app.cli import app
from app.console.console import Console
from app.console.settings import Settings
from tests.console_env import console_client


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cal_api") / "s"
    r = CliRunner().invoke(app, ["synth-board", "--out", str(out), "--pairs", "0", "--views", "15", "--floors", "1"])
    assert r.exit_code == 0, r.output
    return out


def _zip(folder: Path, skip: str = "cameras_truth.json", extra: dict[str, bytes] | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for p in sorted(folder.rglob("*")):
            if p.is_file() and p.name != skip:
                zf.write(p, p.relative_to(folder))
        for name, data in (extra or {}).items():
            zf.writestr(name, data)
    return buf.getvalue()


def test_calibration_over_http(tmp_path: Path, session: Path) -> None:
    client = console_client(Console(Settings(data_dir=tmp_path / "data")))
    with client:
        post = lambda data: client.post(  # noqa: E731
            "/api/calibrations", data={"camera_set": "stage"}, files={"archive": ("s.zip", data, "application/zip")}
        )
        r = post(b"PK not really")
        assert r.status_code == 422 and "not a zip archive" in r.json()["detail"]
        r = post(_zip(session, skip="board.json"))
        assert r.status_code == 422 and "no board.json" in r.json()["detail"]
        r = post(_zip(session, extra={"../evil.txt": b"x"}))
        assert r.status_code == 422 and "unsafe path" in r.json()["detail"]
        assert client.get("/api/camera-sets").json() == []

        r = post(_zip(session))
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        deadline = time.time() + 120
        while (job := client.get(f"/api/jobs/{job_id}").json())["state"] == "running" and time.time() < deadline:
            time.sleep(0.3)
        assert job["state"] == "done", job
        report = job["result"]
        assert set(report["cameras"]) == {"cam0", "cam1"} and report["shared_views"]["cam0-cam1"] >= 2
        assert all(c["rejected"] for c in report["cameras"].values())  # views without the board, with reasons
        cams = client.get("/api/camera-sets/stage").json()
        assert [c["name"] for c in cams["cameras"]] == ["cam0", "cam1"]
        img = client.get(f"/api/calibrations/{job_id}/detections/cam0/view000.jpg")
        assert img.status_code == 200 and img.content[:2] == b"\xff\xd8"
        assert client.get(f"/api/calibrations/{job_id}/detections/cam9/view000.jpg").status_code == 404

        # Areas: checked against what the cameras see, refused with the reasons, then saved.
        good = [{"name": "a", "cameras": ["cam0", "cam1"], "x_range": [0, 3], "z_range": [0, 2]}]
        far = [{"name": "a", "cameras": ["cam0", "cam1"], "x_range": [0, 3], "z_range": [0, 30]}]
        chk = client.post("/api/camera-sets/stage/areas/check", json={"areas": good}).json()
        assert chk["problems"] == []
        chk = client.post(
            "/api/camera-sets/stage/areas/check", json={"areas": good, "stage_x": [0, 3], "stage_z": [0, 4]}
        ).json()
        assert len(chk["problems"]) == 1 and "uncovered" in chk["problems"][0]
        r = client.put("/api/camera-sets/stage/areas", json={"areas": far})
        assert r.status_code == 422 and "does not see" in r.json()["detail"]
        assert client.get("/api/camera-sets/stage/areas").json() == []
        assert client.put("/api/camera-sets/stage/areas", json={"areas": good}).status_code == 200
        saved = json.loads(client.get("/api/camera-sets/stage").text)["areas"]
        assert saved[0]["z_range"] == [0.0, 2.0]
