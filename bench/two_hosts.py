"""The show over two hosts, as docs/cluster.md sets them up: run on machine A (the console's)
against a Ray cluster whose head is on A and whose second node is machine B, started with
the node resources "stage-left" (A) and "stage-right" (B). `make drill-two-hosts`
(bench/two_hosts.sh) makes B a network namespace of this host and runs it; on two real
machines, run it on A after the docs' steps:

    .venv/bin/python bench/two_hosts.py --address A_IP:6379 [--link IFACE]

On the six-camera runway piece (configs/scenarios/runway_6cams_handover.yaml, a walk from
area 0 into area 1; rendered once into the cache) it checks, and prints:

  placement  even cameras on stage-left, odd ones and the fitter on stage-right, as the
             camera set says (every camera's result to the fitter and every estimate
             back cross the link)
  sent       the console sends each frame set's images (a live camera today): the
             estimates equal the single-process pipeline's on every frame set
  read       each worker reads its own camera's footage (the same path on both machines:
             the same checkout and cache): the same equality
  hops       the read run's hops, p50 / p99 ms (capture -> worker -> fitter -> back), its
             frame sets released at a show's clock of DRILL_FPS
  link       with --link, the bytes that crossed the link's interface per frame set, both
             runs
  kill       kill -9 of a camera worker on B mid-run: every frame set still estimated, the
             camera back within 2 s of the kill

Exit 1 when a check fails, with what differed.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from app.cluster.runner import ClusterFrame, ClusterPipeline, FrameRequest, connect  # noqa: E402
from app.cluster.runway import runway_stage  # noqa: E402
from app.console.settings import get_settings  # noqa: E402
from app.profiles import load_profile  # noqa: E402
from app.video import read_frames  # noqa: E402
from estimator.camera import CameraSet  # noqa: E402
from estimator.dictionary import PostureDictionary  # noqa: E402
from estimator.frames import Estimate, FrameSet  # noqa: E402
from estimator.pipeline import Pipeline  # noqa: E402

PIECE = REPO / "configs" / "scenarios" / "runway_6cams_handover.yaml"
LEFT, RIGHT = "stage-left", "stage-right"
#: The rate the kill drill releases frame sets at (a show's clock, slow enough for this host).
DRILL_FPS = 20.0


def log(msg: str) -> None:
    print(msg, flush=True)


def same(a: Estimate, b: Estimate) -> bool:
    """Every number of the two estimates equal."""

    def eq(x: np.ndarray | None, y: np.ndarray | None) -> bool:
        return (x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))

    return (
        a.frame == b.frame
        and a.area == b.area
        and a.posture_index == b.posture_index
        and a.posture_estimated == b.posture_estimated
        and eq(a.position, b.position)
        and eq(a.rotations, b.rotations)
        and eq(a.joints, b.joints)
        and eq(a.smoothed_joints, b.smoothed_joints)
        and a.tracking.keys() == b.tracking.keys()
        and all(eq(a.tracking[n], b.tracking[n]) for n in a.tracking)
    )


def link_bytes(iface: str | None) -> int:
    """Bytes received plus sent on `iface` so far (0 without one)."""
    if iface is None:
        return 0
    stats = Path("/sys/class/net") / iface / "statistics"
    return int((stats / "rx_bytes").read_text()) + int((stats / "tx_bytes").read_text())


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--address", required=True, help="the Ray head, HOST:PORT")
    ap.add_argument("--link", default=None, help="the network interface between A and B (its bytes are counted)")
    ap.add_argument("--fitter", default=RIGHT, choices=(LEFT, RIGHT), help="the machine the fitter runs on")
    args = ap.parse_args()

    nodes = connect(args.address)
    import ray

    resources = [n["Resources"] for n in ray.nodes() if n.get("Alive")]
    hosts = sorted({n["NodeManagerAddress"] for n in ray.nodes() if n.get("Alive")})
    log(f"cluster at {args.address}: {nodes['nodes']} nodes on {hosts}, {nodes['cpus']:.0f} CPUs")
    for side in (LEFT, RIGHT):
        if not any(side in r for r in resources):
            log(f"no node has the resource {side!r}: start the nodes as docs/cluster.md says")
            return 1

    settings = get_settings()
    stage = runway_stage(settings.cache_dir, PIECE, echo=log)
    body = stage.body
    dictionary = PostureDictionary.load(stage.dictionary_path)
    cameras = CameraSet(
        tuple(replace(c, node=LEFT if i % 2 == 0 else RIGHT) for i, c in enumerate(stage.cameras.cameras)),
        stage.cameras.areas,
    )
    config = load_profile("paper").config
    backgrounds = {n: read_frames(stage.background(n), config.silhouette.background_frames) for n in cameras.names}
    frames = {n: read_frames(stage.video(n)) for n in cameras.names}
    count = len(frames[cameras.names[0]])
    pipe = Pipeline(body, dictionary, cameras, config, backgrounds)
    reference = [pipe.update(FrameSet(k, k / 100.0, {n: frames[n][k] for n in cameras.names})) for k in range(count)]
    footage = {n: stage.video(n) for n in cameras.names}
    failed: list[str] = []

    @ray.remote(num_cpus=0)
    def kill_there(pid: int) -> None:
        os.kill(pid, signal.SIGKILL)

    def run(
        read: bool, requests: Callable[[], Iterator[FrameRequest]], kill: str | None = None
    ) -> tuple[list[ClusterFrame], Any]:
        """The frame sets `requests()` makes (once the actors are up) through a new cluster
        pipeline; with `kill`, that camera's worker is killed at frame set 30."""
        with ClusterPipeline(
            body,
            dictionary,
            cameras,
            config,
            backgrounds,
            footage if read else None,
            camera_wait_s=None,
            fitter_node=args.fitter,
        ) as cp:
            placed = cp.placement()
            want = {c.name: [c.node] for c in cameras.cameras} | {"fitter": [args.fitter]}
            if placed != want:
                failed.append(f"placement {placed}, not {want}")
            pid = cp.worker_pids()[kill] if kill else None
            killed_at = None
            before = link_bytes(args.link)
            got = []
            for g in cp.estimates(requests()):
                if pid is not None and g.frame == 30:
                    # kill -9 on the worker's own machine (a process id means nothing on A);
                    # the clock starts before the order goes, so "back" is not flattered
                    killed_at = time.time()
                    ray.get(kill_there.options(resources={RIGHT: 0.001}).remote(pid), timeout=30)
                got.append(g)
            crossed = link_bytes(args.link) - before
        return got, (crossed, killed_at)

    def paced() -> Iterator[FrameRequest]:
        start = time.time() + 0.5
        return (FrameRequest(k, k / 100.0, start + k / DRILL_FPS) for k in range(count))

    def asap() -> Iterator[FrameRequest]:
        # the images with each frame set, captured when the pipeline takes it (as fast as it goes)
        for k in range(count):
            yield FrameRequest(k, k / 100.0, time.time(), {n: frames[n][k] for n in cameras.names})

    for read in (False, True):
        what = "read (each worker reads its footage)" if read else "sent (the console sends the images)"
        got, (crossed, _) = run(read, paced if read else asap)
        differ = [g.frame for g, r in zip(got, reference, strict=True) if g.estimate is None or not same(g.estimate, r)]
        shown = f" {differ[:10]}" if differ else ""
        log(f"{what}: {count} frame sets, {len(differ)} differ from the single process{shown}")
        if differ or len(got) != count:
            failed.append(f"{what}: frames {differ[:10]} differ")
        if args.link:
            log(f"  link {args.link}: {crossed / count / 1e3:.1f} kB per frame set (both ways)")
        if read:
            for hop in ("capture->worker", "worker->fitter", "fit", "fitter->driver", "total"):
                v = [g.hops_ms[hop] for g in got if hop in g.hops_ms]
                log(f"  {hop:16s} p50 {pct(v, 50):6.1f}  p99 {pct(v, 99):6.1f} ms")

    got, (_, killed_at) = run(True, paced, kill="cam1")
    without = [g.frame for g in got if "cam1" in g.missing]
    unestimated = [g.frame for g in got if g.estimate is None]
    back = next((g for g in got if without and g.frame > max(without)), None)
    back_s = None if back is None or killed_at is None else back.capture_ts - killed_at
    log(
        f"kill -9 of cam1's worker (on {RIGHT}) at frame set 30: {len(unestimated)} frame sets without an estimate, "
        f"cam1 missing from {len(without)}, back {'never' if back_s is None else f'{back_s:.2f} s'} after the kill"
    )
    if unestimated or back_s is None or back_s >= 2.0 or not without:
        failed.append(f"kill: unestimated {unestimated[:10]}, missing {without[:10]}, back {back_s}")

    for f in failed:
        log(f"FAILED: {f}")
    log("all checks held" if not failed else f"{len(failed)} checks failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
