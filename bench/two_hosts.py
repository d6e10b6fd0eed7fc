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
  live       the six cameras as live IP cameras (app/ip_cameras.py, the piece's footage as
             MJPEG at 100 fps) served on each machine's own loopback, so that only that
             machine can open them: each worker opens its camera there, the console
             assembles the frame sets from the workers' word of each capture under the live
             show's latency rule. Every frame set sent is estimated, every stream was opened
             once (by its worker), previews come back, and the link carries no images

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
from app.cluster.runway import RunwayStage, runway_stage  # noqa: E402
from app.console.settings import get_settings  # noqa: E402
from app.profiles import load_profile  # noqa: E402
from app.video import read_frames  # noqa: E402
from estimator.camera import CameraSet  # noqa: E402
from estimator.config import EstimatorConfig  # noqa: E402
from estimator.dictionary import PostureDictionary  # noqa: E402
from estimator.frames import FrameSet, same_estimates  # noqa: E402
from estimator.pipeline import Pipeline  # noqa: E402

PIECE = REPO / "configs" / "scenarios" / "runway_6cams_handover.yaml"
LEFT, RIGHT = "stage-left", "stage-right"
#: The rate the kill drill releases frame sets at (a show's clock, slow enough for this host).
DRILL_FPS = 10.0
#: The live cameras' rate, and how long the live drill runs.
CAMERA_FPS = 100.0
LIVE_S = 10.0


def log(msg: str) -> None:
    print(msg, flush=True)


def link_bytes(iface: str | None) -> int:
    """Bytes received plus sent on `iface` so far (0 without one)."""
    if iface is None:
        return 0
    stats = Path("/sys/class/net") / iface / "statistics"
    return int((stats / "rx_bytes").read_text()) + int((stats / "tx_bytes").read_text())


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def live_drill(
    stage: RunwayStage,
    dictionary: PostureDictionary,
    cameras: CameraSet,
    config: EstimatorConfig,
    backgrounds: dict[str, list[np.ndarray]],
    args: argparse.Namespace,
    failed: list[str],
) -> None:
    """The `live` check of the module's docstring."""
    import ray

    from app.cluster.capture import PREVIEW_S
    from app.console.show import MAX_BACKLOG_S
    from app.console.sources import FrameSetAssembler
    from app.ip_cameras import IpCameras

    class CamerasThere:
        """IP cameras served on the loopback of the machine this actor runs on."""

        def __init__(self, videos: dict[str, Path]) -> None:
            self.cams = IpCameras(videos, CAMERA_FPS)

        def urls(self) -> dict[str, str]:
            return self.cams.urls

        def connections(self) -> dict[str, int]:
            return self.cams.connections

    videos = {c.name: stage.video(c.name) for c in cameras.cameras}
    there: Any = ray.remote(num_cpus=0)(CamerasThere)
    servers = {side: there.options(resources={side: 0.001}).remote(videos) for side in (LEFT, RIGHT)}
    urls = {side: ray.get(s.urls.remote(), timeout=120) for side, s in servers.items()}
    live = {c.name: urls[c.node or LEFT][c.name] for c in cameras.cameras}
    sets = []
    with ClusterPipeline(
        stage.body, dictionary, cameras, config, backgrounds, fitter_node=args.fitter, live=live, queue_size=16
    ) as cp:
        assembler = FrameSetAssembler(cp.captures, tolerance_s=0.5 / CAMERA_FPS, max_backlog_s=MAX_BACKLOG_S)
        for cap in cp.captures.values():
            cap.start()
        before = link_bytes(args.link)
        until = time.time() + LIVE_S

        def requests() -> Iterator[FrameRequest]:
            while time.time() < until and (got := assembler.next(timeout_s=5.0)) is not None:
                sets.append(got)
                yield FrameRequest(got.frame_set.frame, got.frame_set.t, got.capture_ts, None, got.captures)

        got = list(cp.estimates(requests(), window=2))
        crossed = link_bytes(args.link) - before
        previews = {n: c.newest_preview() is not None for n, c in cp.captures.items()}
        unmatched = dict(assembler.unmatched)
    opened = {side: ray.get(s.connections.remote(), timeout=30) for side, s in servers.items()}
    for s in servers.values():
        ray.kill(s)
    by_camera = {c.name: opened[c.node or LEFT][c.name] for c in cameras.cameras}
    estimated = sum(g.estimate is not None for g in got)
    located = sum(g.estimate is not None and g.estimate.area is not None for g in got)
    gone = sum(len(g.missing) for g in got)
    total = [g.hops_ms["total"] for g in got if "total" in g.hops_ms]
    log(
        f"live: {len(got)} frame sets in {LIVE_S:.0f} s (skipped by the latency rule: {assembler.skipped}, "
        f"unmatched frames {unmatched}), {estimated} estimated, {located} located, {gone} camera-frames gone"
    )
    log(f"  capture -> estimate p50 {pct(total, 50):.1f}  p99 {pct(total, 99):.1f} ms")
    log(f"  streams opened: {by_camera}; previews from {sorted(n for n, p in previews.items() if p)}")
    if args.link and got:
        log(
            f"  link {args.link}: {crossed / len(got) / 1e3:.1f} kB per frame set (both ways, previews every "
            f"{PREVIEW_S:g} s included)"
        )
    if not got or estimated != len(got) or by_camera != dict.fromkeys(cameras.names, 1) or not all(previews.values()):
        failed.append(f"live: {len(got)} sets, {estimated} estimated, streams {by_camera}, previews {previews}")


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
        differ = [
            g.frame
            for g, r in zip(got, reference, strict=True)
            if g.estimate is None or not same_estimates(g.estimate, r)
        ]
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

    live_drill(stage, dictionary, cameras, config, backgrounds, args, failed)

    for f in failed:
        log(f"FAILED: {f}")
    log("all checks held" if not failed else f"{len(failed)} checks failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
