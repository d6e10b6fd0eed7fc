"""The console under a long history and a busy client (`make bench-console`).

A stored show of 520 s (52,000 estimate records at 100 fps, in the estimate record format
of docs/formats.md, the values random but of real shape) is put in a fresh data folder
beside the demo stage. Then `vfs serve` runs there (from this checkout, or from
`--checkout` to measure an older commit against the same data) and the bench measures:
- the exports of the long show: motion.jsonl, motion.bvh (seconds, MB);
- while the demo show runs: GET /api/shows at 100 requests a second for `--seconds`,
  latency p50/p99, beside the show's frame rate, and the same show's frame rate without
  the requests just before.

    python bench/console_load.py [--checkout PATH] [--seconds 20] [--json out.json]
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
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

from app.console.demo import prepare_demo  # noqa: E402
from app.console.settings import Settings  # noqa: E402
from app.console.store import Store  # noqa: E402


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def long_show_records(names: tuple[str, ...], n: int, seed: int = 0) -> list[dict[str, Any]]:
    """`n` records of the estimate record format, 10 ms apart, 8 takes."""
    rng = np.random.default_rng(seed)

    def quats(k: int) -> np.ndarray:
        q = rng.normal(size=(k, 4))
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    out = []
    for i in range(n):
        rot, srot, jts = quats(len(names)), quats(len(names)), rng.normal(size=(len(names), 3))
        pos = [round(float(x), 5) for x in jts[0]]
        per = lambda a, nd: {nm: [round(float(x), nd) for x in a[j]] for j, nm in enumerate(names)}  # noqa: E731
        out.append(
            {
                "frame": i % (n // 8),
                "seq": i,
                "take": i // (n // 8),
                "t": round(i * 0.01, 6),
                "capture_ts": round(1.7e9 + i * 0.01, 6),
                "position": pos,
                "position_h": pos[:1] + pos[2:],
                "posture_index": int(rng.integers(0, 2000)),
                "posture_estimated": True,
                "score": 0.8,
                "camera_scores": {"cam0": 0.8, "cam1": 0.8},
                "area": "area0",
                "joints": per(jts, 5),
                "rotations": per(rot, 6),
                "smoothed": {"position": pos, "playhead": float(i), "joints": per(jts, 5), "rotations": per(srot, 6)},
                "timings_ms": {"observe": 3.0, "fit": 5.0},
            }
        )
    return out


def prepare(data: Path, frames: int) -> dict[str, Any]:
    """The data folder: the demo stage registered, and a stopped show of `frames` records."""
    settings = Settings(data_dir=data)
    store = Store(settings.db_path)
    spec = prepare_demo(settings, store, log)
    from estimator.body import Body

    body = Body.load(store.asset("body", spec.body)["path"])  # type: ignore[index]
    show_id = store.create_show("long", spec.model_dump(mode="json"))
    records = long_show_records(tuple(body.skeleton.names), frames)
    for i in range(0, len(records), 1000):
        store.append_motion(show_id, records[i : i + 1000])
    store.update_show(show_id, state="stopped", started_at=time.time() - frames / 100, stopped_at=time.time())
    store.close()
    return {"long_show": show_id, "spec": spec.model_dump(mode="json")}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_server(checkout: Path, data: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    env = os.environ | {"VFS_DATA_DIR": str(data), "VFS_PORT": str(port), "VFS_HOST": "127.0.0.1", "VFS_NO_TOKEN": "1"}
    cmd = [sys.executable, "-m", "app.cli", "serve", "--no-viewer"]
    proc = subprocess.Popen(cmd, cwd=checkout, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            if httpx.get(f"{url}/api/health", timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            time.sleep(0.3)
    proc.kill()
    raise RuntimeError("vfs serve did not come up")


def timed_get(url: str) -> tuple[float, int]:
    t0 = time.perf_counter()
    size = 0
    with httpx.stream("GET", url, timeout=600) as r:
        r.raise_for_status()
        for chunk in r.iter_bytes():
            size += len(chunk)
    return time.perf_counter() - t0, size


def show_fps(url: str, show_id: int, seconds: float) -> float:
    """Frame sets the running show processed per second over `seconds` (its stored count)."""
    a = httpx.get(f"{url}/api/shows/{show_id}", timeout=30).json()
    time.sleep(seconds)
    b = httpx.get(f"{url}/api/shows/{show_id}", timeout=30).json()
    return (b["live"]["frames"] - a["live"]["frames"]) / seconds if b.get("live") and a.get("live") else float("nan")


def list_load(url: str, rate_hz: float, seconds: float) -> list[float]:
    """GET /api/shows paced at `rate_hz` from 4 client threads; each request's seconds."""
    latencies: list[float] = []
    lock = threading.Lock()
    t_end = time.perf_counter() + seconds
    period = 4 / rate_hz

    def worker(offset: float) -> None:
        with httpx.Client(timeout=30) as client:
            due = time.perf_counter() + offset
            while due < t_end:
                time.sleep(max(0.0, due - time.perf_counter()))
                t0 = time.perf_counter()
                client.get(f"{url}/api/shows").raise_for_status()
                with lock:
                    latencies.append(time.perf_counter() - t0)
                due += period

    threads = [threading.Thread(target=worker, args=(i / rate_hz,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return latencies


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkout", type=Path, default=REPO, help="the checkout whose `vfs serve` is measured")
    ap.add_argument("--frames", type=int, default=52_000, help="records of the long show (100 per second)")
    ap.add_argument("--seconds", type=float, default=20.0, help="how long the request load runs")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    load = os.getloadavg()[0]
    host = f"{platform.node()}: {os.cpu_count()} cores, load {load:.2f} at the start"
    with tempfile.TemporaryDirectory(prefix="vfs-console-load-") as tmp:
        data = Path(tmp) / "data"
        log(f"bench console: a show of {args.frames} records")
        prep = prepare(data, args.frames)
        proc, url = start_server(args.checkout, data)
        try:
            out: dict[str, Any] = {"host": host, "checkout": str(args.checkout), "frames": args.frames}
            for fmt in ("jsonl", "bvh"):
                s, size = timed_get(f"{url}/api/shows/{prep['long_show']}/motion.{fmt}")
                out[f"export_{fmt}_s"], out[f"export_{fmt}_mb"] = round(s, 2), round(size / 2**20, 1)
                log(f"  motion.{fmt}: {s:.2f} s, {size / 2**20:.1f} MB")
            show = httpx.post(f"{url}/api/shows", json=prep["spec"], timeout=60).json()
            httpx.post(f"{url}/api/shows/{show['id']}/start", timeout=300)
            deadline = time.time() + 300
            while httpx.get(f"{url}/api/shows/{show['id']}", timeout=30).json()["state"] != "running":
                if time.time() > deadline:
                    raise RuntimeError("the demo show did not start")
                time.sleep(0.5)
            while httpx.get(f"{url}/api/shows/{show['id']}", timeout=30).json()["live"]["frames"] < 200:
                if time.time() > deadline:
                    raise RuntimeError("the demo show processes no frames")
                time.sleep(0.5)  # the first frames compile and warm what the fit needs
            out["show_fps_alone"] = round(show_fps(url, show["id"], args.seconds / 2), 1)
            result: dict[str, float] = {}
            fps_thread = threading.Thread(target=lambda: result.update(fps=show_fps(url, show["id"], args.seconds)))
            fps_thread.start()
            lat = np.array(list_load(url, 100.0, args.seconds))
            fps_thread.join()
            out["list_requests"] = int(lat.size)
            out["list_rate_hz"] = round(lat.size / args.seconds, 1)
            out["list_p50_ms"] = round(float(np.percentile(lat, 50)) * 1000, 1)
            out["list_p99_ms"] = round(float(np.percentile(lat, 99)) * 1000, 1)
            out["show_fps_with_requests"] = round(result["fps"], 1)
            httpx.post(f"{url}/api/shows/{show['id']}/stop", timeout=120)
        finally:
            proc.terminate()
            proc.wait(30)
    print(json.dumps(out, indent=1))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
