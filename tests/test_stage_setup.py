"""The setup steps' API (app/console/api/stage.py) in-process: footage uploads refused with
the file or camera named and nothing kept, the empty stage a recording brings, a body
preview and a body made from the sliders."""

from __future__ import annotations

from pathlib import Path

from app.console.console import Console
from app.console.settings import Settings
from tests.conftest import needs_gl
from tests.console_env import Stage, console_client

pytestmark = needs_gl


def test_footage_backgrounds_and_bodies(tmp_path: Path, console_stage: Stage) -> None:
    console = Console(Settings(data_dir=tmp_path / "data"))
    console_stage.register(console.store)
    videos = {p.name: p.read_bytes() for p in console_stage.footage.glob("*.mkv")}

    def upload(name: str, files: dict[str, bytes]):  # type: ignore[no-untyped-def]
        return client.post(
            "/api/footage",
            data={"name": name, "camera_set": "test"},
            files=[("files", (n, b, "video/x-matroska")) for n, b in files.items()],
        )

    with console_client(console) as client:
        r = upload("a", {"notes.txt": b"x"})
        assert r.status_code == 422 and "name each video after its camera" in r.json()["detail"]
        r = upload("a", {"cam7.mkv": videos["cam0.mkv"]})
        assert r.status_code == 422 and "camera 'cam7' is not in camera set 'test'" in r.json()["detail"]
        r = upload("a", {"cam0.mkv": videos["cam0.mkv"]})
        assert r.status_code == 422 and "no footage for cameras ['cam1']" in r.json()["detail"]
        r = upload("a", {"cam0.mkv": videos["cam0.mkv"], "cam1.mkv": b"not a video"})
        assert r.status_code == 422 and r.json()["detail"].startswith("camera cam1: ") and r.json()["field"] == "files"
        assert not (tmp_path / "data" / "footage" / "a").exists()  # nothing kept of a refused upload
        r = upload("a", videos)
        assert r.status_code == 201, r.text
        source = r.json()["source"]
        assert set(source["paths"]) == {"cam0", "cam1"} and set(source["backgrounds"]) <= {"cam0", "cam1"}
        assert upload("a", videos).status_code == 409
        bg = client.post("/api/sources/background", json={"camera_set": "test", "source": source})
        assert bg.status_code == 200 and set(bg.json()["snapshots"]) == {"cam0", "cam1"}

        png = client.get("/api/bodies/preview", params={"height": 0.8})
        assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
        assert client.get("/api/bodies/preview", params={"height": 2}).status_code == 422
        made = client.post("/api/bodies", json={"name": "tall", "phenotype": {"height": 0.8}})
        assert made.status_code == 201 and made.json()["meta"]["phenotype"]["height"] == 0.8
        assert client.post("/api/bodies", json={"name": "tall", "phenotype": {}}).status_code == 409
        assert "tall" in [b["name"] for b in client.get("/api/bodies").json()]
