"""The console's REST API and pose stream, in-process (TestClient), on a small rendered stage."""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from app.console.console import Console
from app.console.server import resolve_access
from app.console.settings import Settings
from estimator.bvh import read_bvh
from tests.conftest import needs_gl
from tests.console_env import Stage, console_client

pytestmark = needs_gl


@pytest.fixture(scope="module")
def stage(console_stage: Stage) -> Stage:
    return console_stage


def _client(tmp_path: Path, stage: Stage, token: str | None = None) -> tuple[TestClient, Console]:
    console = Console(Settings(data_dir=tmp_path / "data", token=token))
    stage.register(console.store)
    return console_client(console), console


def _wait(pred, timeout_s: float = 30.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError("condition not reached in time")


def test_a_show_runs_streams_and_exports(tmp_path: Path, stage: Stage) -> None:
    client, _console = _client(tmp_path, stage)
    with client:
        assert client.get("/api/health").json()["status"] == "ok"
        show = client.post("/api/shows", json=stage.show_spec(loop=True)).json()
        assert show["state"] == "created"
        with client.websocket_connect("/ws/pose") as ws:
            started = client.post(f"/api/shows/{show['id']}/start").json()
            assert started["state"] in ("starting", "running")
            hello = json.loads(ws.receive_text())
            if hello["type"] == "frame":  # the hello precedes the first frame of a show
                hello = json.loads(ws.receive_text())
            announced = json.loads(ws.receive_text())  # then the take it begins with
            assert announced == {"type": "take", "show": show["id"], "take": 0, "run": 0} | {
                "capture_ts": announced["capture_ts"]
            }
            first = json.loads(ws.receive_text())
            while first["type"] == "take":  # a short take may have ended already
                first = json.loads(ws.receive_text())
            assert hello["type"] == "hello" and len(hello["skeleton"]["joints"]) == 31
            assert hello["camera_fps"] == hello["fps"] == 100.0
            assert first["type"] == "frame" and first["show"] == show["id"]
            assert first["capture_ts"] <= first["estimate_ts"] <= first["send_ts"]
            frames = [first]
            while len(frames) < 40:
                msg = json.loads(ws.receive_text())
                if msg["type"] == "frame":
                    frames.append(msg)
        # In order: a looping recording's frame numbers start again with each take.
        assert all((b["take"], b["frame"]) > (a["take"], a["frame"]) for a, b in itertools.pairwise(frames))
        assert any(f["rotations"] is not None for f in frames), "the pose never arrived"

        status = client.get(f"/api/shows/{show['id']}").json()["live"]
        assert {c["name"] for c in status["cameras"]} == {"cam0", "cam1"}
        jpeg = client.get("/api/cameras/cam0/frame.jpg")
        assert jpeg.status_code == 200 and jpeg.content[:2] == b"\xff\xd8"
        assert client.get("/api/cameras/nope/frame.jpg").status_code == 404

        assert client.post(f"/api/shows/{show['id']}/stop").json()["state"] == "stopped"
        done = client.get(f"/api/shows/{show['id']}").json()
        lines = client.get(f"/api/shows/{show['id']}/motion.jsonl").text.splitlines()
        assert len(lines) == done["frames"] >= 40
        rec = json.loads(lines[-1])
        assert {"frame", "t", "position", "rotations", "smoothed", "capture_ts"} <= set(rec)
        bvh = client.get(f"/api/shows/{show['id']}/motion.bvh")
        assert bvh.status_code == 200
        path = tmp_path / "show.bvh"
        path.write_bytes(bvh.content)
        # The default take is the first with two smoothed frames or more (a looping show's
        # first take may be cut short under load), resampled at the cameras' 100 fps.
        per_take: dict[int, set[float]] = {}
        for r in map(json.loads, lines):
            if r["smoothed"]["rotations"] and r["smoothed"]["position"] is not None:
                per_take.setdefault(r.get("take", 0), set()).add(r["t"])
        first = min(k for k, ts in per_take.items() if len(ts) >= 2)
        span = max(per_take[first]) - min(per_take[first])
        got = read_bvh(path)
        assert got.num_frames == int(span * 100 + 1e-6) + 1 and abs(got.frame_time - 0.01) < 1e-9
        # One take, a time range, another rate and centimetres; the name says which.
        t0 = min(per_take[first])
        r = client.get(
            f"/api/shows/{show['id']}/motion.bvh",
            params={"take": first, "start_s": t0, "end_s": t0 + 0.2, "fps": 30, "unit": "cm"},
        )
        assert r.status_code == 200, r.text
        assert f"show{show['id']}-take{first}-" in r.headers["content-disposition"]
        (tmp_path / "part.bvh").write_bytes(r.content)
        part = read_bvh(tmp_path / "part.bvh", unit=0.01)
        assert abs(part.frame_time - 1 / 30) < 1e-6 and 1 <= part.num_frames <= 7
        assert abs(part.offsets[1:] * 0.01 - got.offsets[1:]).max() < 1e-5  # the same rig, in cm
        spans = client.get(f"/api/shows/{show['id']}/takes").json()
        assert {s["take"] for s in spans} >= set(per_take) and sum(s["records"] for s in spans) == len(lines)
        part_lines = client.get(
            f"/api/shows/{show['id']}/motion.jsonl", params={"take": first, "start_s": t0, "end_s": t0 + 0.2}
        ).text.splitlines()
        assert part_lines and all(
            json.loads(x)["take"] == first and t0 <= json.loads(x)["t"] <= t0 + 0.2 for x in part_lines
        )
        r = client.get(f"/api/shows/{show['id']}/motion.bvh", params={"start_s": 2, "end_s": 1})
        assert r.status_code == 422 and r.json()["field"] == "end_s"
        assert done["stats"]["cameras"][0]["captured"] > 0
        history = client.get("/api/shows").json()
        assert history[0]["id"] == show["id"] and history[0]["state"] == "stopped"

        # Run again, same settings: the next take after the stored ones, announced first.
        last_take = max(json.loads(line).get("take", 0) for line in lines)
        with client.websocket_connect("/ws/pose") as ws:
            assert client.post(f"/api/shows/{show['id']}/start").status_code == 200
            seen: list[dict] = []
            while not any(m["type"] == "frame" and m["take"] > last_take for m in seen):
                seen.append(json.loads(ws.receive_text()))
        again = next(m for m in seen if m["type"] == "take" and m["take"] == last_take + 1)
        assert again["run"] == 1 and seen.index(again) < len(seen) - 1
        assert client.post(f"/api/shows/{show['id']}/stop").json()["state"] == "stopped"
        both = [json.loads(line) for line in client.get(f"/api/shows/{show['id']}/motion.jsonl").text.splitlines()]
        assert len(both) == client.get(f"/api/shows/{show['id']}").json()["frames"] > len(lines)
        assert len({r["seq"] for r in both}) == len(both)  # nothing of the first run overwritten
        assert [json.loads(line) for line in lines] == both[: len(lines)]
        assert {r["take"] for r in both[len(lines) :]} >= {last_take + 1}
        assert client.get(f"/api/shows/{show['id']}").json()["stats"]["runs"] == 2


def test_bad_requests_are_answered_with_reasons(tmp_path: Path, stage: Stage) -> None:
    client, _ = _client(tmp_path, stage)
    with client:
        spec = stage.show_spec()
        r = client.post("/api/shows", json=spec | {"body": "nobody"})
        assert r.status_code == 404 and "no body named 'nobody'" in r.json()["detail"]
        assert r.json()["field"] == "body"
        src = {"kind": "recorded", "paths": {"cam0": spec["source"]["paths"]["cam0"]}}
        r = client.post("/api/shows", json=spec | {"source": src})
        assert r.status_code == 422 and "camera set" in r.json()["detail"] and r.json()["field"] == "source"
        bad_paths = {"cam0": str(tmp_path / "data" / "a.mkv"), "cam1": str(tmp_path / "data" / "b.mkv")}
        r = client.post("/api/shows", json=spec | {"source": {"kind": "recorded", "paths": bad_paths}})
        assert r.status_code == 422 and "footage not found" in r.json()["detail"]
        assert r.json()["field"] == "source.paths"
        # Sources are tried when the show is made: a file that is no video is refused then.
        not_video = tmp_path / "notes.mkv"
        not_video.write_text("not a video")
        paths = spec["source"]["paths"] | {"cam1": str(not_video)}
        r = client.post("/api/shows", json=spec | {"source": spec["source"] | {"paths": paths}})
        assert r.status_code == 422 and r.json()["field"] == "source.paths", r.text
        assert r.json()["detail"].startswith("camera cam1: ") and "cam0" not in r.json()["detail"]
        checked = client.post("/api/sources/check", json={"camera_set": spec["camera_set"], "source": spec["source"]})
        cams = checked.json()["cameras"]
        assert {n: c["ok"] for n, c in cams.items()} == {"cam0": True, "cam1": True}, cams
        import base64

        assert base64.b64decode(cams["cam0"]["snapshot"])[:2] == b"\xff\xd8"  # a JPEG of what it saw
        odd = spec["source"] | {"paths": {"cam0": spec["source"]["paths"]["cam0"], "cam7": str(not_video)}}
        cams = client.post("/api/sources/check", json={"camera_set": spec["camera_set"], "source": odd}).json()[
            "cameras"
        ]
        assert "has no source" in cams["cam1"]["error"] and "not in the camera set" in cams["cam7"]["error"]
        r = client.post("/api/shows", json=spec | {"posture_every": 0})
        assert r.status_code == 422
        assert client.post("/api/shows/999/start").status_code == 404
        show = client.post("/api/shows", json=spec).json()
        assert client.post(f"/api/shows/{show['id']}/stop").status_code == 409
        assert client.post(f"/api/shows/{show['id']}/start").status_code == 200
        other = client.post("/api/shows", json=spec).json()
        r = client.post(f"/api/shows/{other['id']}/start")
        assert r.status_code == 409 and "is running" in r.json()["detail"]
        assert client.post(f"/api/shows/{show['id']}/stop").status_code == 200
        r = client.post(f"/api/shows/{show['id']}/start")  # run again
        assert r.status_code == 200, r.text
        r = client.post(f"/api/shows/{show['id']}/start")
        assert r.status_code == 409 and "is running" in r.json()["detail"]
        assert client.post(f"/api/shows/{show['id']}/stop").status_code == 200

        cams = client.get("/api/camera-sets/test").json()
        broken = cams | {"areas": [{"name": "a", "cameras": ["cam0", "cam9"], "x_range": [0, 1], "z_range": [0, 1]}]}
        r = client.put("/api/camera-sets/test", json=broken)
        assert r.status_code == 422 and "cam9" in r.json()["detail"]
        assert client.get("/api/camera-sets/test").json() == cams  # nothing saved
        r = client.put(
            "/api/camera-sets/test/areas", json={"areas": [{"name": "a", "cameras": ["cam0"], "x_range": [0, 1]}]}
        )
        assert r.status_code == 422
        assert client.get("/api/camera-sets/test/areas").json() == cams["areas"]
        r = client.put("/api/camera-sets/test/areas", json=cams["areas"])  # a bare list: not the body's shape
        assert r.status_code == 422 and r.json()["field"] == "(request)" and "object" in r.json()["detail"]
        assert client.put("/api/camera-sets/test/areas", json={"areas": cams["areas"]}).json() == cams["areas"]
        assert client.put("/api/camera-sets/copy", json=cams).status_code == 200
        assert client.get("/api/camera-sets").json() == ["copy", "test"]

        r = client.post(
            "/api/dictionaries",
            data={"name": "x", "body": "test"},
            files=[("files", ("a.txt", b"hello", "text/plain"))],
        )
        assert r.status_code == 422 and "only BVH" in r.json()["detail"]
        r = client.post(
            "/api/dictionaries",
            data={"name": "x", "body": "test"},
            files=[("files", ("a.bvh", b"HIERARCHY\nnonsense", "text/plain"))],
        )
        assert r.status_code == 422 and "a.bvh" in r.json()["detail"]
        assert [d["name"] for d in client.get("/api/dictionaries").json()] == ["test"]


def test_dictionary_from_uploaded_bvh(tmp_path: Path, stage: Stage, body) -> None:
    """A BVH recording of the rig (as a show exports it) uploaded, built into a dictionary."""
    from app.console.demo import DEMO_SCENARIO, rehearsals
    from estimator.bvh import motion_from_rotations, write_bvh
    from estimator.synth.scenario import load_scenario, motion_for

    scenario, base_dir = load_scenario(DEMO_SCENARIO)
    m = motion_for(rehearsals(scenario)[0], body.skeleton, body.hb, base_dir).resample(30.0)
    bvh = tmp_path / "rehearsal.bvh"
    write_bvh(motion_from_rotations(body.skeleton, m.local_rotations, m.root_positions, m.frame_time), bvh)
    client, _ = _client(tmp_path, stage)
    with client:
        r = client.post(
            "/api/dictionaries",
            data={"name": "uploaded", "body": "test", "fps": "30"},
            files=[("files", (bvh.name, bvh.read_bytes(), "text/plain"))],
        )
        assert r.status_code == 202, r.text
        job = r.json()
        _wait(lambda: client.get(f"/api/jobs/{job['id']}").json()["state"] != "running", 120)
        job = client.get(f"/api/jobs/{job['id']}").json()
        assert job["state"] == "done", job
        assert job["progress"] == 1.0 and abs(job["result"]["input_poses"] - m.num_frames) <= 1  # resampling ends
        assert 10 < job["result"]["prototypes"] < m.num_frames
        assert "uploaded" in [d["name"] for d in client.get("/api/dictionaries").json()]
        r = client.post(
            "/api/dictionaries",
            data={"name": "uploaded", "body": "test"},
            files=[("files", (bvh.name, bvh.read_bytes(), "text/plain"))],
        )
        assert r.status_code == 409 and "exists" in r.json()["detail"]


TOKEN = "s3cret-s3cret-s3cret"


def test_token_guards_control_and_stream(tmp_path: Path, stage: Stage) -> None:
    client, _ = _client(tmp_path, stage, token=TOKEN)
    with client:
        assert client.get("/api/health").status_code == 200
        assert client.get("/api/shows").status_code == 401
        assert client.get("/api/shows", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert client.get("/api/shows", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
        assert client.get(f"/api/shows?access_token={TOKEN}").status_code == 200  # reads: images, downloads
        spec = stage.show_spec(loop=False)
        r = client.post(f"/api/shows?access_token={TOKEN}", json=spec)  # a change must carry the header
        assert r.status_code == 401
        assert client.get("/api/shows", headers={"Authorization": f"Bearer {TOKEN}"}).json() == []
        with client.websocket_connect("/ws/pose") as ws:  # accepted, then closed with the policy code
            with pytest.raises(WebSocketDisconnect) as closed:
                ws.receive_text()
            assert closed.value.code == 1008 and "token" in closed.value.reason
        with client.websocket_connect("/ws/pose", headers={"Authorization": f"Bearer {TOKEN}"}):
            pass


def test_access_settings_for_serve(tmp_path: Path) -> None:
    """A configured token must be long and without spaces; without one the console makes its
    own, kept for the next start; no token at all only on loopback."""
    for bad in (" ", "a", "short-token", "has a space in it, long enough"):
        with pytest.raises(ValueError, match="VFS_TOKEN"):
            resolve_access(Settings(data_dir=tmp_path, token=bad))
    assert resolve_access(Settings(data_dir=tmp_path, token=TOKEN)).token == TOKEN
    first = resolve_access(Settings(data_dir=tmp_path / "a", host="0.0.0.0")).token
    assert first is not None and len(first) >= 16
    assert resolve_access(Settings(data_dir=tmp_path / "a")).token == first
    assert (tmp_path / "a" / "console-token").stat().st_mode & 0o077 == 0
    assert resolve_access(Settings(data_dir=tmp_path / "b", no_token=True)).token is None
    with pytest.raises(ValueError, match="without a token"):
        resolve_access(Settings(data_dir=tmp_path / "b", host="0.0.0.0", no_token=True))


def test_a_bumped_camera_is_flagged_and_recovered(tmp_path: Path, stage: Stage) -> None:
    """cam1's footage turned by 0.8 degrees after its empty-stage clip was taken."""
    import shutil

    import cv2
    import numpy as np

    from app.video import open_writer, read_frames

    folder = tmp_path / "bumped"
    shutil.copytree(stage.footage, folder)
    cam = stage.cameras.camera("cam1")
    R_turn = cv2.Rodrigues(np.radians([0.0, 0.8, 0.0]))[0]
    H = cam.K @ R_turn @ np.linalg.inv(cam.K)
    frames = read_frames(folder / "cam1.mkv")
    w = open_writer(folder / "cam1.mkv", cam.fps, cam.size_wh)
    for f in frames:
        w.write(cv2.warpPerspective(f, H, cam.size_wh, borderMode=cv2.BORDER_REPLICATE))
    w.release()
    client, _ = _client(tmp_path, stage)
    spec = stage.show_spec()
    spec["source"]["paths"] = {c: str(folder / Path(p).name) for c, p in spec["source"]["paths"].items()}
    with client:
        show = client.post("/api/shows", json=spec).json()
        client.post(f"/api/shows/{show['id']}/start")

        def states() -> dict[str, str]:
            return {c["name"]: c["state"] for c in client.get("/api/cameras").json()}

        _wait(lambda: states().get("cam1") == "bumped", 30)
        cams = {c["name"]: c for c in client.get("/api/cameras").json()}
        assert cams["cam0"]["state"] != "bumped" and cams["cam1"]["bump_px"] > 3
        assert cams["cam0"]["skew_ms"] == 0.0  # recorded footage: one clock
        assert client.post("/api/cameras/cam0/recover").status_code == 409
        r = client.post("/api/cameras/cam1/recover").json()
        assert abs(r["turn_deg"] - 0.8) < 0.1, r
        client.post(f"/api/shows/{show['id']}/stop")
        saved = client.get("/api/camera-sets/test").json()["cameras"][1]
        err = np.degrees(np.linalg.norm(cv2.Rodrigues(np.array(saved["R"]) @ (R_turn @ cam.R).T)[0]))
        assert err < 0.1, err
