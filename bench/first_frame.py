"""Time from Start to the first estimated frame set of a show, cold and warm (issue 31).

A real `vfs serve --no-viewer` (a child process) on the demo stage, a looping show with the
best profile and posture on every frame, started over the API; the bench polls the show
every 20 ms and prints, from the Start request:
  running      when the show first says `running`
  first frame  when its first estimated frame set is stored
Cold: numba's on-disk cache in a fresh, empty folder (NUMBA_CACHE_DIR), so every kernel
compiles, and the demo footage's decoded frames removed from the console's cache (a checkout
that keeps them), as on a fresh machine. Warm: a new server process with both as the cold
run left them. `--checkout` measures other checkouts (an older commit, for before and after) on the
same data, one after the other, with the same Python environment.

    .venv/bin/python bench/first_frame.py [--checkout PATH ...] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

from app.console.demo import prepare_demo  # noqa: E402
from app.console.settings import Settings, get_settings  # noqa: E402
from app.console.sources import decoded_cache_file  # noqa: E402
from app.console.store import Store  # noqa: E402


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def open_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def measure(checkout: Path, data: Path, spec: dict[str, Any], numba_cache: Path) -> dict[str, Any]:
    """One server process, one show started: seconds to `running` and to the first frame."""
    port = open_port()
    env = os.environ | {
        "VFS_DATA_DIR": str(data),
        "VFS_PORT": str(port),
        "VFS_HOST": "127.0.0.1",
        "VFS_NO_TOKEN": "1",
        "NUMBA_CACHE_DIR": str(numba_cache),
    }
    cmd = [sys.executable, "-m", "app.cli", "serve", "--no-viewer"]
    proc = subprocess.Popen(cmd, cwd=checkout, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(600):
            try:
                if httpx.get(f"{url}/api/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        show = httpx.post(f"{url}/api/shows", json=spec, timeout=30).json()
        t0 = time.perf_counter()
        httpx.post(f"{url}/api/shows/{show['id']}/start", timeout=600)
        running = first = None
        steps: list[str] = []
        while first is None and time.perf_counter() - t0 < 600:
            rec = httpx.get(f"{url}/api/shows/{show['id']}", timeout=30).json()
            live = rec.get("live") or {}
            now = time.perf_counter() - t0
            step = (live.get("starting") or {}).get("step")
            if step and (not steps or steps[-1] != step):
                steps.append(step)
            if running is None and rec["state"] == "running" and live.get("state", "running") == "running":
                running = now
            if rec["frames"] > 0:
                first = now
            time.sleep(0.02)
        httpx.post(f"{url}/api/shows/{show['id']}/stop", timeout=600)
        return {"running_s": running, "first_frame_s": first, "steps": steps}
    finally:
        proc.terminate()
        proc.wait(30)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkout", type=Path, nargs="*", default=[REPO], help="checkouts to measure, in turn")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    print(f"host {platform.node()}, {os.cpu_count()} CPUs, load {load:.2f}, Python {platform.python_version()}")
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="vfs-bench-first-") as tmp:
        data = Path(tmp) / "data"
        settings: Settings = get_settings().model_copy(update={"data_dir": data, "database": None})
        store = Store(settings.db_path)
        spec = prepare_demo(settings, store, log).model_dump(mode="json")
        store.close()
        spec |= {"name": "first frame", "profile": "best", "posture_every": 1, "max_posture_every": 4}
        for checkout in args.checkout:
            cache = Path(tmp) / f"numba-{len(results)}"
            cache.mkdir()
            for kind in ("cold", "warm"):
                if kind == "cold":
                    for footage in spec["source"]["paths"].values():
                        decoded_cache_file(settings.cache_dir / "decoded", Path(footage)).unlink(missing_ok=True)
                log(f"first frame: {checkout}, {kind} ...")
                r = measure(checkout, data, spec, cache) | {"checkout": str(checkout), "cache": kind}
                results.append(r)
                print(
                    f"{checkout} | {kind} | running after {r['running_s']:.1f} s | first frame after "
                    f"{r['first_frame_s']:.1f} s | steps: {', '.join(r['steps']) or '-'}",
                    flush=True,
                )
    print(f"load at the end {os.getloadavg()[0]:.2f}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
