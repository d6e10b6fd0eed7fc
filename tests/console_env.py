"""A small stage for the console tests: 2.5 s of the demo choreography on two cameras, its
dictionary from rehearsals (other performances), registered in a console database."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
from fastapi.testclient import TestClient

from app.console.console import Console
from app.console.demo import DEMO_SCENARIO, demo_dictionary
from app.console.server import create_app
from app.console.store import Store
from app.synth import render_scenario
from app.video import VIDEO_EXT
from estimator.body import Body
from estimator.camera import CameraSet
from estimator.synth.scenario import load_scenario
from tests.footage_cache import footage_key, kept_footage

REPO = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Stage:
    body_path: Path
    dictionary_path: Path
    footage: Path
    cameras: CameraSet

    def register(self, store: Store, name: str = "test") -> None:
        store.put_asset("body", name, self.body_path)
        store.put_asset("dictionary", name, self.dictionary_path)
        store.put_camera_set(name, self.cameras.to_dict())

    def show_spec(self, name: str = "test", loop: bool = True, every: int = 4) -> dict:
        paths = {c.name: str(self.footage / f"{c.name}{VIDEO_EXT}") for c in self.cameras.cameras}
        return {
            "name": name,
            "body": name,
            "dictionary": name,
            "camera_set": name,
            "posture_every": every,
            "source": {"kind": "recorded", "paths": paths, "loop": loop},
        }


def build_stage(body: Body, folder: Path, cache_dir: Path | None = None) -> Stage:
    """The stage in `folder`; its footage rendered there, or kept in `cache_dir` and
    rendered only when something that shapes it changed (tests/footage_cache.py)."""
    scenario, base_dir = load_scenario(DEMO_SCENARIO)
    scenario = scenario.model_copy(update={"name": "console_test", "duration_s": 2.5, "background_s": 0.3})
    body_path = folder / "body.npz"
    body.save(body_path)

    def render(out: Path) -> None:
        render_scenario(scenario, base_dir, body, out)

    if cache_dir is None:
        footage = folder / "footage"
        render(footage)
    else:
        key = footage_key(scenario.model_dump(mode="json"), body_path)
        footage = kept_footage(cache_dir, "console_stage", key, render)
    dictionary = demo_dictionary(body, scenario, base_dir, folder / "dictionary.npz")
    return Stage(body_path, dictionary, footage, CameraSet.load(footage / "cameras.json"))


def estimate_records(stage: Stage, out: Path, profile: str, every: int) -> list[dict]:
    """The records `vfs estimate` writes for the stage's footage with `profile`, posture every
    `every`-th frame (what a lossless replay through the console must store)."""
    import json

    from typer.testing import CliRunner

    from app.cli import app

    videos = [str(stage.footage / f"{c.name}{VIDEO_EXT}") for c in stage.cameras.cameras]
    args = ["estimate", "--body", str(stage.body_path), "--dictionary", str(stage.dictionary_path)]
    args += ["--cameras", str(stage.footage / "cameras.json"), "--out", str(out), "--profile", profile]
    args += ["--posture-every", str(every), *[x for v in videos for x in ("--videos", v)]]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    return [json.loads(line) for line in out.read_text().splitlines()]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServerProcess:
    """`vfs serve` in a child process on free ports, with its own data folder. Without
    `token` the console generates its own, as for an operator; `client` (an httpx client)
    and `page_url` carry it."""

    def __init__(self, data_dir: Path, token: str | None = None, viewer: bool = False, no_token: bool = False) -> None:
        self.data_dir = data_dir
        self.port = free_port()
        self.viewer_port = free_port()
        self.env = os.environ | {
            "VFS_DATA_DIR": str(data_dir),
            "VFS_PORT": str(self.port),
            "VFS_VIEWER_PORT": str(self.viewer_port),
            "VFS_HOST": "127.0.0.1",
        }
        if token:
            self.env["VFS_TOKEN"] = token
        self.no_token = no_token
        if no_token:
            self.env["VFS_NO_TOKEN"] = "1"
        self.viewer = viewer
        self.proc: subprocess.Popen | None = None
        self.url = f"http://127.0.0.1:{self.port}"
        self.token = token
        self.client = httpx.Client(base_url=self.url, timeout=30)
        self.log_path = data_dir.parent / f"vfs-serve-{self.port}.log"

    def page_url(self, path: str = "/") -> str:
        """A console page's URL as `vfs serve` prints it: with the token, once."""
        return f"{self.url}{path}?token={self.token}" if self.token else f"{self.url}{path}"

    @property
    def ws_headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def start(self, timeout_s: float = 60.0) -> ServerProcess:
        args = [sys.executable, "-m", "app.cli", "serve"] + ([] if self.viewer else ["--no-viewer"])
        # A file, not a pipe: a server that logs much would block on a pipe nobody reads.
        self.log = open(self.log_path, "wb")  # noqa: SIM115 (closed in stop/kill)
        self.proc = subprocess.Popen(args, env=self.env, cwd=REPO, stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            if self.proc.poll() is not None:
                out = self.log_path.read_text(errors="replace")
                raise RuntimeError(f"vfs serve exited with {self.proc.returncode}:\n{out}")
            try:
                if httpx.get(f"{self.url}/api/health", timeout=1).status_code == 200:
                    if self.token is None and not self.no_token:
                        self.token = (self.data_dir / "console-token").read_text().strip()
                    if self.token:
                        self.client.headers["Authorization"] = f"Bearer {self.token}"
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError("vfs serve did not answer within the timeout")

    def output(self) -> str:
        """What the server has printed."""
        return self.log_path.read_text(errors="replace") if self.log_path.is_file() else ""

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        if self.proc is not None:
            self.log.close()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.kill()
        if self.proc is not None:
            self.log.close()


def console_client(console: Console) -> TestClient:
    """The console's app in-process. TestClient names the host `testserver` (its websockets
    too), which the console allows here as an operator would allow a DNS name."""
    console.settings = console.settings.model_copy(update={"allowed_hosts": "testserver"})
    return TestClient(create_app(console))
