"""What stalls a live show's thread, in the same run, in turns, four ways:

- the show's motion written on the show thread (`Store.append_motion` every 0.2 s, as the
  show did) or handed to `MotionWriter` (app/console/motion_writer.py), as it does now;
- the garbage collector as Python sets it, or the heap frozen once set up
  (app/heap.py, as a show and its observing process do now).

A stand-in show thread works through frames at 100 per second: each frame turns a real
estimate into its record (`estimate_record`, as the show does) and a fixed amount of numpy
work besides; every 20th frame it stores the 20 records of the last 0.2 s. This process
imports what the show's process does (the console's web server, numba, SciPy) and holds
a body and a dictionary; it prints how many objects the collector tracks and what one full
collection of them takes.
Printed per way: the time per frame (p50, p99, max, ms), which is what a frame set behind
a stall waits, and the time the storing call itself took on the show thread.

    .venv/bin/python bench/show_stalls.py [--seconds 10] [--rounds 3]

The records are those of `make bench`'s clip (built once into $VFS_CACHE_DIR/bench by
bench/run.py), posture on every frame; the database is a fresh one per run, in a
temporary folder under the data folder's file system.
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "bench")]

import run as bench  # noqa: E402

import app.console.server  # noqa: E402, F401  (the show's process imports the web server: its objects too)
from app.console.motion_writer import MotionWriter  # noqa: E402
from app.console.settings import get_settings  # noqa: E402
from app.console.store import Store  # noqa: E402
from app.heap import freeze_long_lived, thaw_long_lived  # noqa: E402
from app.records import estimate_record  # noqa: E402
from estimator.config import load_config  # noqa: E402
from estimator.frames import Estimate, FrameSet  # noqa: E402
from estimator.pipeline import Pipeline  # noqa: E402

BATCH = 20  # frames per write: the show's flush_s of 0.2 s at 100 fps


def clip_estimates(frames: int = 60) -> tuple[list[Estimate], tuple[str, ...]]:
    body, clip, dictionary = bench.assets(get_settings().cache_dir / "bench")
    cams, backgrounds, videos = bench.clip_frames(clip)
    config = load_config(REPO / "configs" / "profiles" / "paper.yaml").model_copy(update={"posture_every": 1})
    pipe = Pipeline(body, dictionary, cams, config, backgrounds)
    n = len(next(iter(videos.values())))
    ests = [pipe.update(FrameSet(f, f / 100.0, {c: v[f] for c, v in videos.items()})) for f in range(n)]
    return [e for e in ests if e.joints is not None][-frames:], body.skeleton.names


def show_thread(ests: list[Estimate], names: tuple[str, ...], seconds: float, threaded: bool) -> dict[str, float]:
    """Frames at 100 per second for `seconds`; returns the per-frame and per-store times, ms."""
    work = np.random.default_rng(0).standard_normal((240, 320)).astype(np.float32)
    with tempfile.TemporaryDirectory(dir=get_settings().data_dir.parent) as tmp:
        store = Store(Path(tmp) / "vfs.sqlite")
        show = store.create_show("bench", {})
        writer = MotionWriter(store, show) if threaded else None
        frame_ms, store_ms, pending = [], [], []
        start = time.perf_counter()
        for f in range(int(seconds * 100)):
            due = start + f / 100.0
            while (now := time.perf_counter()) < due:
                time.sleep(min(0.001, due - now))
            t0 = time.perf_counter()
            np.sort(work, axis=1)  # stands in for the fit's numpy work
            pending.append(estimate_record(ests[f % len(ests)], names) | {"seq": f})
            if len(pending) == BATCH:
                t1 = time.perf_counter()
                if writer is not None:
                    writer.submit(pending)
                else:
                    store.append_motion(show, pending)
                store_ms.append((time.perf_counter() - t1) * 1e3)
                pending = []
            frame_ms.append((time.perf_counter() - t0) * 1e3)
        if writer is not None and writer.close() is not None:
            raise RuntimeError(f"the writer failed: {writer.error}")
        stored = sum(1 for _ in store.motion_json(show))
        store.close()
    assert stored == len(frame_ms) // BATCH * BATCH, (stored, len(frame_ms))
    a, s = np.array(frame_ms), np.array(store_ms)
    return {
        "frame_p50": float(np.median(a)),
        "frame_p99": float(np.percentile(a, 99)),
        "frame_max": float(a.max()),
        "store_p50": float(np.median(s)),
        "store_p99": float(np.percentile(s, 99)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="show seconds per run")
    ap.add_argument("--rounds", type=int, default=3, help="runs of each way, in turns")
    args = ap.parse_args()
    ests, names = clip_estimates()
    print(f"host: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()}")
    t0 = time.perf_counter()
    gc.collect()
    print(f"a full collection here: {len(gc.get_objects())} objects tracked, {(time.perf_counter() - t0) * 1e3:.0f} ms")
    ways = [(threaded, frozen) for frozen in (False, True) for threaded in (False, True)]

    def label(threaded: bool, frozen: bool) -> str:
        return ("handed to MotionWriter" if threaded else "written on the show thread") + (
            ", heap frozen" if frozen else ", gc as is"
        )

    rows: dict[str, list[dict[str, float]]] = {label(*w): [] for w in ways}
    for r in range(args.rounds):
        for threaded, frozen in ways if r % 2 == 0 else ways[::-1]:
            name = label(threaded, frozen)
            if frozen:
                freeze_long_lived()
            try:
                got = show_thread(ests, names, args.seconds, threaded)
            finally:
                if frozen:
                    thaw_long_lived()
            rows[name].append(got)
            print(
                f"round {r + 1} {name:40}: frame p50/p99/max {got['frame_p50']:.2f}/{got['frame_p99']:.2f}/"
                f"{got['frame_max']:.1f} ms, storing call p50/p99 {got['store_p50']:.2f}/{got['store_p99']:.2f} ms"
            )
    print(f"medians over {args.rounds} rounds, {int(args.seconds * 100)} frames each:")
    for name, runs in rows.items():
        med = {k: float(np.median([g[k] for g in runs])) for k in runs[0]}
        print(
            f"  {name:40}: frame p50/p99/max {med['frame_p50']:.2f}/{med['frame_p99']:.2f}/{med['frame_max']:.1f} ms,"
            f" storing call p50/p99 {med['store_p50']:.2f}/{med['store_p99']:.2f} ms"
        )
    print(f"load at the end {os.getloadavg()}")


if __name__ == "__main__":
    main()
