"""The live show's figures, run by `make bench-live` (not a test: it measures this machine).

For the demo footage replayed at its real rate (100 fps) through a real `vfs serve
--no-viewer` (a child process, as a crew runs it), for {2, 4 cameras} x {paper, best
profile} x {the demo dictionary, one of about 4,000 prototypes}: the show asks for posture
on every frame (degrading to every 4th) with the scheduler of `vfs estimate`, and, as the
baseline in the same run, the same show run one update after the other with the posture
rate held and each posture frame waiting for its fit (`plan: inline`, `max_posture_every`
= 1, `posture_wait_ms` null: the loop the console had before).
Printed per run, over a window after the start:

  sets/s       frame sets estimated per second
  done         the share of the cameras' frame sets that were estimated (the rest skipped
               by the latency rule or dropped from a camera's queue)
  posture      the posture interval in force: its median and the share of frames at each
  send p50/99  capture -> websocket send, ms (from the messages a client receives here);
               in brackets capture -> estimate done (the rest is the hand-over to the
               event loop and the websocket's writer)
  posture age  per message that brings a new posture: ms from the capture of the frame
               set it was fitted to (`posture_frame`) to the send, p50/p99: the same
               frames' send latency, except for fits that came late (the show's
               `posture_wait_ms`), which count from their own frame's capture; and
               how many fits came late in the window
  cpu          CPU seconds per second of the server's main process and of each child
               (the observing process)
  where        from the show's stored records of the window (`GET /api/shows/{id}/
               motion.jsonl`, their `timings_ms`): the fitting half's milliseconds per
               posture frame (mean/p90) and per other frame (mean), and the cameras' half
               (foreground and tracking of all cameras) per frame set (mean/p90): which
               half leaves the cameras no room; and the posture fits' own milliseconds
               (mean/p90), on their thread beside the fitting half

The large dictionary: the shared rehearsal takes 001-008 of all nine contents when
../shared/data/rehearsals exists (about 3,800 prototypes at 7 degrees), else procedural
rehearsals with every joint jittered to about 4,000 prototypes. Its motions are not the
demo's choreography, so it measures the cost of a dictionary that size, not accuracy.

    .venv/bin/python bench/live.py [--seconds 10] [--cameras 2 4] [--profiles paper best FILE.yaml]
        [--dictionaries demo large] [--posture-wait-ms MS|none]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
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
import numpy as np
import websockets  # here, not when the window opens: its import would take a core from the show

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from app.cache import cached_body  # noqa: E402
from app.console.demo import prepare_demo  # noqa: E402
from app.console.settings import Settings, get_settings  # noqa: E402
from app.console.store import Store  # noqa: E402
from app.schedule import compiled_runtime, describe_runtime, passive_openmp_threads  # noqa: E402
from estimator.body import Body, Phenotype  # noqa: E402
from estimator.config import load_config  # noqa: E402
from estimator.dictionary import build_dictionary  # noqa: E402
from estimator.skeleton import DEFAULT_POSTURE_JOINTS  # noqa: E402

REHEARSALS = REPO.parent / "shared" / "data" / "rehearsals" / "bandai-namco-2-normal"
LARGE_PROTOTYPES = 4000


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def machine() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or "unknown CPU"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{cpu}, {os.cpu_count()} cores, load {load:.2f}, Python {platform.python_version()}"


def large_dictionary(body: Body, path: Path) -> Path:
    """About 4,000 prototypes (see the module docstring), built once into `path`."""
    if path.is_file():
        return path
    from estimator.bvh import read_bvh
    from estimator.retarget import retarget

    if REHEARSALS.is_dir():
        files = [f for f in sorted(REHEARSALS.glob("*.bvh")) if int(f.stem.rsplit("_", 1)[1]) <= 8]
        motions = [retarget(read_bvh(f), body.skeleton).resample(60.0) for f in files]
        log(f"bench live: large dictionary from {len(files)} rehearsal takes")
    else:
        from run import first_poses, jittered_pool

        motions = first_poses(jittered_pool(body, 30), 12000)
        log("bench live: large dictionary from jittered procedural rehearsals (no ../shared rehearsals)")
    d = build_dictionary(body.skeleton, motions, DEFAULT_POSTURE_JOINTS, math.radians(7.0))
    d.save(path)
    log(f"bench live: {d.num_prototypes} prototypes")
    return path


def prepare(settings: Settings, cameras: list[int]) -> dict[int, dict[str, Any]]:
    """Register the demo stages (2 and/or 4 cameras) and the large dictionary in the data
    folder's database; returns per camera count the demo's show spec (JSON)."""
    store = Store(settings.db_path)
    specs = {}
    try:
        for n in cameras:
            specs[n] = prepare_demo(settings, store, log, None, n).model_dump(mode="json")
        body, _ = cached_body(settings.cache_dir, Phenotype())
        big = large_dictionary(body, settings.cache_dir / "bench" / "dictionary_live_large.npz")
        store.put_asset("dictionary", "large", big, {"from": "bench/live.py"})
    finally:
        store.close()
    return specs


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, seconds."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def children(pid: int) -> list[int]:
    """The process's children, whichever of its threads started them."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            continue
    return sorted(set(out))


async def read_stream(url: str, seconds: float) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    async with websockets.connect(url, max_size=None) as ws:
        end = time.time() + seconds
        while time.time() < end:
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=max(0.01, end - time.time()))
            except TimeoutError:
                break
            msg = json.loads(raw)
            if msg.get("type") == "frame":
                msg["received"] = time.time()
                out.append(msg)
    return out


def run_show(url: str, port: int, pid: int, spec: dict[str, Any], warmup: float, seconds: float) -> dict[str, Any]:
    show = httpx.post(f"{url}/api/shows", json=spec, timeout=30).json()
    if "id" not in show:
        raise RuntimeError(f"the show was refused: {show}")
    httpx.post(f"{url}/api/shows/{show['id']}/start", timeout=120)
    deadline = time.time() + 300
    while httpx.get(f"{url}/api/shows/{show['id']}").json()["state"] != "running":
        if time.time() > deadline:
            raise RuntimeError("the show did not start within 300 s")
        time.sleep(0.2)
    time.sleep(warmup)
    before = httpx.get(f"{url}/api/shows/{show['id']}").json()["live"]
    procs = [pid, *children(pid)]
    cpu0 = {p: cpu_seconds(p) for p in procs}
    t0 = time.time()
    msgs = asyncio.run(read_stream(f"ws://127.0.0.1:{port}/ws/pose", seconds))
    elapsed = time.time() - t0
    after = httpx.get(f"{url}/api/shows/{show['id']}").json()["live"]
    cpu = [(cpu_seconds(p) - cpu0[p]) / elapsed for p in procs if os.path.exists(f"/proc/{p}")]
    httpx.post(f"{url}/api/shows/{show['id']}/stop", timeout=120)
    stored = httpx.get(f"{url}/api/shows/{show['id']}/motion.jsonl", timeout=120).text.splitlines()
    records = [json.loads(line) for line in stored if line]
    window = [r for r in records if t0 <= r["capture_ts"] <= t0 + elapsed]
    fps = float(spec_fps(after))
    done = (after["frames"] - before["frames"]) / elapsed
    send = np.array([m["send_ts"] - m["capture_ts"] for m in msgs]) * 1e3
    estimated = np.array([m["estimate_ts"] - m["capture_ts"] for m in msgs]) * 1e3
    rates = np.array([m["posture_every"] for m in msgs])
    age = posture_age_ms(msgs, records)
    return {
        "sets_per_s": done,
        "done_share": done / fps,
        "skipped": after["skipped"] - before["skipped"],
        "late_postures": after.get("late_postures", 0) - before.get("late_postures", 0),
        "posture_median": float(np.median(rates)) if rates.size else float("nan"),
        "posture_share": {int(r): float(np.mean(rates == r)) for r in np.unique(rates)},
        "send_p50_ms": percentile(send, 50),
        "send_p99_ms": percentile(send, 99),
        "estimated_p50_ms": percentile(estimated, 50),
        "estimated_p99_ms": percentile(estimated, 99),
        "posture_age_p50_ms": percentile(age, 50),
        "posture_age_p99_ms": percentile(age, 99),
        "messages": len(msgs),
        "cpu": cpu,
        "plan": after["plan"],
    } | halves(window)


def posture_age_ms(msgs: list[dict[str, Any]], records: list[dict[str, Any]]) -> np.ndarray:
    """Per message that brings a new posture (`posture_estimated`), ms from the capture of
    the frame set it was fitted to (`posture_frame`, its capture time from the stored
    records) to the message's send: the age of the posture a renderer gets. Where the
    fit is not late that frame is the message's own."""
    captured = {(r.get("take"), r["frame"]): r["capture_ts"] for r in records}
    ages = [
        m["send_ts"] - captured[(m.get("take"), m["posture_frame"])]
        for m in msgs
        if m.get("posture_estimated") and (m.get("take"), m.get("posture_frame")) in captured
    ]
    return np.array(ages) * 1e3


def halves(records: list[dict[str, Any]]) -> dict[str, float]:
    """The two halves' milliseconds per frame set in stored estimate records: the fitting
    half (`total` less foreground and tracking) on posture frames and on the others, and
    the cameras' half (foreground and tracking)."""
    timed = [r for r in records if "timings_ms" in r]
    observe = np.array([r["timings_ms"].get("foreground", 0.0) + r["timings_ms"].get("tracking", 0.0) for r in timed])
    fit = np.array([r["timings_ms"].get("total", 0.0) for r in timed]) - observe
    posture = np.array([bool(r.get("posture_estimated")) for r in timed], bool)
    # the posture fits' own time (on a thread of their own where the show does not wait)
    fits = np.array([r["timings_ms"]["posture_fit"] for r in timed if "posture_fit" in r["timings_ms"]])
    return {
        "posture_fit_mean_ms": float(np.mean(fits)) if fits.size else float("nan"),
        "posture_fit_p90_ms": percentile(fits, 90),
        "fit_posture_mean_ms": float(np.mean(fit[posture])) if posture.any() else float("nan"),
        "fit_posture_p90_ms": percentile(fit[posture], 90),
        "fit_other_mean_ms": float(np.mean(fit[~posture])) if (~posture).any() else float("nan"),
        "observe_mean_ms": float(np.mean(observe)) if observe.size else float("nan"),
        "observe_p90_ms": percentile(observe, 90),
    }


def percentile(values: np.ndarray, q: float) -> float:
    """The q-th percentile of `values` (NaN where there are none)."""
    return float(np.percentile(values, q)) if values.size else float("nan")


def spec_fps(live: dict[str, Any]) -> float:
    """The cameras' rate (their recent capture fps, the slowest camera's)."""
    return min(c["fps"] for c in live["cameras"]) or 100.0


def fmt(r: dict[str, Any]) -> str:
    share = " ".join(f"{k}:{v:.0%}" for k, v in sorted(r["posture_share"].items()))
    cpu = "+".join(f"{c:.2f}" for c in r["cpu"])
    return (
        f"{r['sets_per_s']:6.1f} sets/s, done {r['done_share']:5.1%}, posture median {r['posture_median']:.0f} "
        f"({share}), send p50/p99 {r['send_p50_ms']:.1f}/{r['send_p99_ms']:.1f} ms "
        f"(estimated {r['estimated_p50_ms']:.1f}/{r['estimated_p99_ms']:.1f}), posture age p50/p99 "
        f"{r['posture_age_p50_ms']:.1f}/{r['posture_age_p99_ms']:.1f} ms ({r['late_postures']} fits late), "
        f"cpu {cpu} ({r['plan']})\n"
        f"              where: fit {r['fit_posture_mean_ms']:.1f}/{r['fit_posture_p90_ms']:.1f} ms a posture frame, "
        f"{r['fit_other_mean_ms']:.2f} ms another; "
        f"cameras {r['observe_mean_ms']:.1f}/{r['observe_p90_ms']:.1f} ms a set; "
        f"posture fits {r['posture_fit_mean_ms']:.1f}/{r['posture_fit_p90_ms']:.1f} ms"
    )


def profile_fields(profile: str) -> dict[str, Any]:
    """The show spec's fields for `profile`: a profile's name, or for a YAML file its
    settings as the config body (the console stores the show as a custom profile)."""
    if not profile.endswith((".yaml", ".yml")):
        return {"profile": profile}
    return {"config": load_config(Path(profile)).model_dump(mode="json")}


def main() -> None:
    passive_openmp_threads()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="measured window per run")
    ap.add_argument("--warmup", type=float, default=4.0, help="seconds after the start before measuring")
    ap.add_argument("--cameras", type=int, nargs="*", default=[2, 4])
    ap.add_argument(
        "--profiles",
        nargs="*",
        default=["paper", "best"],
        help="profile names, or YAML files of estimator settings (sent as the show's config body)",
    )
    ap.add_argument("--dictionaries", nargs="*", default=["demo", "large"])
    ap.add_argument(
        "--posture-wait-ms",
        type=lambda v: None if v == "none" else float(v),
        default=None,
        help="the scheduled show's posture_wait_ms (default none, the console's: every posture frame waits "
        "for its fit)",
    )
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    print(f"compiled (this process; the server runs the same install): {describe_runtime(compiled_runtime())}")
    with tempfile.TemporaryDirectory(prefix="vfs-bench-live-") as tmp:
        settings = get_settings().model_copy(update={"data_dir": Path(tmp), "database": None})
        specs = prepare(settings, args.cameras)
        port = free_port()
        env = os.environ | {"VFS_DATA_DIR": tmp, "VFS_PORT": str(port), "VFS_HOST": "127.0.0.1", "VFS_NO_TOKEN": "1"}
        cmd = [sys.executable, "-m", "app.cli", "serve", "--no-viewer"]
        server = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        url = f"http://127.0.0.1:{port}"
        results: list[dict[str, Any]] = []
        try:
            for _ in range(300):
                try:
                    if httpx.get(f"{url}/api/health", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.2)
            print(f"\ndemo footage at 100 fps, {args.seconds:g} s measured per run after {args.warmup:g} s")
            for n in args.cameras:
                for dictionary in args.dictionaries:
                    for profile in args.profiles:
                        stage = {k: v for k, v in specs[n].items() if k not in ("profile", "config")}
                        base = stage | {"dictionary": dictionary} | profile_fields(profile)
                        scheduled = base | {"posture_every": 1, "max_posture_every": 4, "plan": "auto"}
                        scheduled["posture_wait_ms"] = args.posture_wait_ms
                        baseline = base | {"posture_every": 1, "max_posture_every": 1, "plan": "inline"}
                        baseline["posture_wait_ms"] = None  # the loop before: each fit waited for
                        row: dict[str, Any] = {"cameras": n, "dictionary": dictionary, "profile": profile}
                        for label, spec in (("scheduled", scheduled), ("baseline", baseline)):
                            log(f"bench live: {n} cameras, {dictionary}, {profile}, {label} ...")
                            row[label] = run_show(url, port, server.pid, spec, args.warmup, args.seconds)
                        results.append(row)
                        print(f"{n} cameras, {dictionary} dictionary, {profile}:")
                        print(f"  scheduled: {fmt(row['scheduled'])}")
                        print(f"  baseline:  {fmt(row['baseline'])}")
        finally:
            server.terminate()
            server.wait(10)
    print(f"machine at the end: {machine()}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
