"""The posture frame's cost in two checkouts of this repository, run in turns, and whether
they give the same estimates. On a box whose speed swings from minute to minute (one run of
`make bench` against another moves the paper profile's mean by a quarter), one run of each
compares the minutes more than the code; rounds in turns let the swings hit both alike.

    .venv/bin/python bench/checkouts.py OLD NEW [--rounds 8] [--configs profiles/paper.yaml ...] [--every 1]
        [--threads N]

OLD and NEW are folders holding a checkout (`git worktree add /tmp/old <commit>`). Each round
runs OLD's code, then NEW's (the order flips every round), each in a child process with
its own folder first on the path. A child runs `make bench`'s clip, body and procedural
dictionary (built once into $VFS_CACHE_DIR/bench by `bench/run.py`), posture on every
frame (`--every N`: every Nth, as a show behind runs it), the cameras on two threads as
`vfs estimate` does; `--threads N` gives numba N threads (the live show's fit has one on
two cores). It runs each configuration
(paths under configs/) on 10 frames to compile, then times all 400 frames.

Printed: per round each configuration's mean posture time (`Estimate.timings_ms`), then
per configuration the median over the rounds with the range, the median of the per-round
ratios to the first configuration's mean (the same checkout, the same round), and whether
both checkouts gave the same estimates on every frame (rotations and scores, exactly).
Exit code 0 when every configuration's estimates are the same, 1 when one differs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

DEFAULT_CONFIGS = ["profiles/paper.yaml", "ablations/outlines.yaml", "profiles/best.yaml"]


def child(root: Path, out: Path, configs: list[str], every: int) -> None:
    """Run the configurations with `root`'s code (first on sys.path) and write their mean
    posture times (JSON) and estimates (npz) beside `out`."""
    sys.path[:0] = [str(root), str(root / "bench")]
    from concurrent.futures import ThreadPoolExecutor

    import run as bench  # `root`'s bench/run.py: its clip, body and dictionary

    from app.console.settings import get_settings
    from app.schedule import compiled_runtime, describe_runtime, passive_openmp_threads
    from estimator.config import load_config
    from estimator.frames import FrameSet
    from estimator.pipeline import Pipeline

    passive_openmp_threads()  # as `vfs estimate` runs
    body, clip, dictionary = bench.assets(get_settings().cache_dir / "bench")
    cams, backgrounds, videos = bench.clip_frames(clip)
    fps = cams.cameras[0].fps
    n = len(next(iter(videos.values())))
    means: dict[str, float] = {}
    estimates: dict[str, np.ndarray] = {}
    with ThreadPoolExecutor(max_workers=2) as pool:
        for name in configs:
            cfg = load_config(root / "configs" / name).model_copy(update={"posture_every": every})
            warm = {k: v[:10] for k, v in videos.items()}  # compiles what the timed run calls
            bench.run_clip(Pipeline(body, dictionary, cams, cfg, backgrounds, pool.map), warm, fps)
            pipe = Pipeline(body, dictionary, cams, cfg, backgrounds, pool.map)
            posture, rows = [], []
            for f in range(n):
                e = pipe.update(FrameSet(f, f / fps, {k: v[f] for k, v in videos.items()}))
                if e.posture_estimated:
                    posture.append(e.timings_ms["posture"])
                rot = np.full(4 * body.skeleton.num_joints, np.nan) if e.rotations is None else np.ravel(e.rotations)
                rows.append(np.append(rot, np.nan if e.score is None else e.score))
            means[name] = float(np.mean(posture))
            estimates[name] = np.array(rows)
    out.write_text(json.dumps({"means": means, "compiled": describe_runtime(compiled_runtime())}))
    np.savez(out.with_suffix(".npz"), *[estimates[c] for c in configs])


def run_child(root: Path, out: Path, configs: list[str], every: int, threads: int | None) -> dict[str, object]:
    env = dict(os.environ, PYTHONPATH=str(root))
    if threads is not None:
        env["NUMBA_NUM_THREADS"] = str(threads)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(root), str(out), "--configs", *configs]
    cmd += ["--every", str(every)]
    done = subprocess.run(cmd, env=env, cwd=root, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"error: the run of {root} failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
    return json.loads(out.read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old", type=Path, nargs="?", help="folder of the checkout to compare against")
    ap.add_argument("new", type=Path, nargs="?", help="folder of the checkout with the change")
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--configs", nargs="+", default=DEFAULT_CONFIGS, help="paths under each checkout's configs/")
    ap.add_argument("--every", type=int, default=1, help="posture every Nth frame (default: every frame)")
    ap.add_argument("--threads", type=int, help="numba threads in each run (default: numba's, one per core)")
    ap.add_argument("--child", nargs=2, type=Path, metavar=("ROOT", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child[0].resolve(), args.child[1], args.configs, args.every)
        return
    from run import machine  # here, not at the top: a child imports its own checkout's bench/run.py

    if args.old is None or args.new is None:
        ap.error("give the two checkouts' folders, OLD and NEW")
    roots = {"old": args.old.resolve(), "new": args.new.resolve()}
    for label, root in roots.items():
        missing = [c for c in args.configs if not (root / "configs" / c).is_file()]
        if not (root / "bench" / "run.py").is_file() or missing:
            what = f"no {', '.join('configs/' + c for c in missing)}" if missing else "no bench/run.py"
            sys.exit(f"error: {label} checkout {root}: {what}. Give a folder holding a checkout of this repository.")
    if args.rounds < 1:
        sys.exit("error: --rounds must be at least 1")
    if args.every < 1 or (args.threads is not None and args.threads < 1):
        sys.exit("error: --every and --threads must be at least 1")
    print(f"machine: {machine()}", flush=True)
    times: dict[str, list[dict[str, float]]] = {"old": [], "new": []}
    compiled: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for label in ("old", "new") if r % 2 == 0 else ("new", "old"):
                ran = run_child(roots[label], Path(tmp) / f"{label}.json", args.configs, args.every, args.threads)
                means: dict[str, float] = ran["means"]  # type: ignore[assignment]
                compiled[label] = str(ran["compiled"])
                times[label].append(means)
                print(f"round {r + 1} {label}: " + ", ".join(f"{c} {m:.2f} ms" for c, m in means.items()), flush=True)
        same = {}
        for i, c in enumerate(args.configs):
            a, b = (np.load(Path(tmp) / f"{label}.npz")[f"arr_{i}"] for label in ("old", "new"))
            same[c] = a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))
    print(f"after:   load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for label in ("old", "new"):
        print(f"compiled ({label}): {compiled[label]}")
    first = args.configs[0]
    for c in args.configs:
        cells = []
        for label in ("old", "new"):
            ms = [t[c] for t in times[label]]
            ratio = np.median([t[c] / t[first] for t in times[label]])
            cells.append(f"{label} {np.median(ms):.2f} ms ({min(ms):.2f}-{max(ms):.2f}), {ratio:.2f}x {first}")
        print(f"{c}: " + "; ".join(cells) + f"; estimates {'the same' if same[c] else 'DIFFER'}")
    sys.exit(0 if all(same.values()) else 1)


if __name__ == "__main__":
    main()
