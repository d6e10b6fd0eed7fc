"""The show spread over machines with Ray (issue 32), run by `make bench-cluster` (not a
test: it measures this machine).

On the whole-runway footage (configs/scenarios/runway_6cams.yaml, rendered once into the
cache), frames [0, --frames): she walks through area 0 into area 1. For 2 cameras (area
0's pair), 4 (areas 0 and 1) and 6 (all three areas), with the chosen profile and posture
on every frame:

  equal     the frame sets whose estimates the cluster and the single process give to the
            bit (`--frames 2258` runs the whole runway, down and back, three areas)
  single    frame sets per second of the single-process console's scheduler
            (`app.schedule.planned_pipeline` with `thread_plan` for this machine), fed as
            fast as it takes them, the frames decoded beforehand (as the console preloads
            recorded footage)
  cluster   the same frame sets through `app.cluster.runner.ClusterPipeline` on a local Ray
            cluster (this machine; a camera worker per camera that decodes its own footage,
            one fitter), fed as fast as it takes them (at most --window in flight)
  hops      the cluster again, frame sets released at half the rate it sustained (so that
            no queue grows), p50 / p99 ms: capture -> worker (decode, foreground and
            tracking of the slowest camera), worker -> fitter (its result to the fitter's
            having them all), the fit, fitter -> driver (the estimate back), capture ->
            estimate in all
  payload   bytes a camera-frame carries to the fitter, mean and max

Then one hop between two actors Ray placed, a camera-frame's payload at six cameras' rate,
over Ray's actor calls and over a ZeroMQ socket between the same actors (the one the
cameras' results go over): the payloads' age at the receiver and the machine's CPU per payload.

Then the projection: the cost of one camera-frame (decode, foreground, tracking) and of one
fit (posture every frame), each alone on this machine; what the cluster and the driver add
per actor and frame set (the widest rig's cluster run was CPU-bound: its cores' time per
frame set less those costs); and from them how many machines of this kind (cores as here) six cameras at 100 fps
with posture on every frame need.

    .venv/bin/python bench/cluster.py [--frames 400] [--cameras 2 4 6] [--profile paper]
        [--dictionary runway|large] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from live import large_dictionary, machine  # noqa: E402

from app.cluster.actors import CameraWorker, Fitter  # noqa: E402
from app.cluster.runway import runway_stage  # noqa: E402
from app.console.settings import get_settings  # noqa: E402
from app.profiles import load_profile  # noqa: E402
from app.schedule import (  # noqa: E402
    compiled_runtime,
    describe_runtime,
    passive_openmp_threads,
    planned_pipeline,
    thread_plan,
)
from app.video import read_frames  # noqa: E402
from estimator.dictionary import PostureDictionary  # noqa: E402
from estimator.frames import Estimate, FrameSet, same_estimates  # noqa: E402
from estimator.posture.index import SearchIndex  # noqa: E402

#: The cameras of each size of rig: the pairs of the first areas.
RIGS = {2: ["cam0", "cam1"], 4: ["cam0", "cam1", "cam2", "cam3"], 6: [f"cam{i}" for i in range(6)]}
CAMERA_FPS = 100.0


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def single_process(
    run_args: tuple[Any, ...], frames: dict[str, list[np.ndarray]], count: int
) -> tuple[float, list[Estimate]]:
    """Frame sets per second of the console's own scheduler, as fast as it goes, and its
    estimates."""
    body, dictionary, cams, cfg, backgrounds, index = run_args
    plan = thread_plan(os.cpu_count() or 1, len(cams.cameras))
    sets = (FrameSet(k, k / CAMERA_FPS, {n: frames[n][k] for n in cams.names}) for k in range(count))
    with planned_pipeline(body, dictionary, cams, cfg, backgrounds, plan, index) as run:
        run.pipeline.update(FrameSet(0, 0.0, {n: frames[n][0] for n in cams.names}))  # compiled kernels
        run.pipeline.reset()
        t0 = time.perf_counter()
        estimates = list(run.estimates(sets))
        return len(estimates) / (time.perf_counter() - t0), estimates


def cluster_runs(
    run_args: tuple[Any, ...], footage: dict[str, Path], count: int, window: int
) -> tuple[float, dict[str, tuple[float, float]], list[int], int, list[Estimate | None]]:
    """The cluster's sustained frame sets per second, its hops when paced at half that, the
    payload of each camera-frame, the frame sets that missed a camera, and the estimates of
    the run as fast as it goes."""
    from app.cluster.runner import ClusterPipeline, FrameRequest

    body, dictionary, cams, cfg, backgrounds, index = run_args
    with ClusterPipeline(body, dictionary, cams, cfg, backgrounds, footage, index, camera_wait_s=None) as cp:
        t0 = time.perf_counter()
        got = list(cp.estimates((FrameRequest(k, k / CAMERA_FPS, 0.0) for k in range(count)), window))
        fps = len(got) / (time.perf_counter() - t0)
        cp.reset()
        rate = fps / 2
        start = time.time() + 0.2
        paced = (FrameRequest(k, k / CAMERA_FPS, start + k / rate) for k in range(count))
        paced_got = list(cp.estimates(paced, window))
    keys = ("capture->worker", "worker->fitter", "fit", "fitter->driver", "total")
    hops = {k: (pct([g.hops_ms[k] for g in paced_got], 50), pct([g.hops_ms[k] for g in paced_got], 99)) for k in keys}
    payload = [g.payload_bytes // len(cams.cameras) for g in got]
    missed = sum(1 for g in got + paced_got if g.missing)
    return fps, hops, payload, missed, [g.estimate for g in got]


def costs_alone(
    run_args: tuple[Any, ...], footage: dict[str, Path], count: int
) -> tuple[float, float, dict[str, float]]:
    """ms per camera-frame (decode, foreground, tracking: one worker, one camera) and ms per
    frame of the fit (posture every frame) from those results, each alone in this process."""
    body, dictionary, cams, cfg, backgrounds, index = run_args
    per_camera = []
    results: dict[str, list[Any]] = {}
    for name in cams.names:
        worker = CameraWorker(cams.camera(name), cfg, np.asarray(backgrounds[name]), footage[name])
        worker.warm_up()
        t0 = time.perf_counter()
        results[name] = [worker.observe(k, k / CAMERA_FPS) for k in range(count)]
        per_camera.append((time.perf_counter() - t0) * 1e3 / count)
    fitter = Fitter(body, dictionary, cams, cfg, backgrounds, index)
    fitter.fit(0, 0.0, [results[n][0] for n in cams.names])  # compiled kernels
    fitter.reset()
    posture = []
    t0 = time.perf_counter()
    for k in range(count):
        est = fitter.fit(k, k / CAMERA_FPS, [results[n][k] for n in cams.names])
        if est.posture_estimated:
            posture.append(est.timings_ms["posture"])
    fit_ms = (time.perf_counter() - t0) * 1e3 / count
    stages = {"posture p50": pct(posture, 50), "posture p99": pct(posture, 99)}
    return float(np.mean(per_camera)), fit_ms, stages


class Producer:
    """One end of the transport comparison (a Ray actor): makes camera-sized payloads."""

    def __init__(self) -> None:
        self.sock: Any = None

    def make(self, size: int) -> np.ndarray:
        out = np.zeros(size, np.uint8)
        out[:8] = np.frombuffer(np.float64(time.time()).tobytes(), np.uint8)
        return out

    def bind(self) -> str:
        import zmq

        self.sock = zmq.Context.instance().socket(zmq.PUSH)
        port = self.sock.bind_to_random_port("tcp://127.0.0.1")
        return f"tcp://127.0.0.1:{port}"

    def push(self, count: int, size: int, rate_hz: float) -> None:
        start = time.time()
        for k in range(count):
            wait = start + k / rate_hz - time.time()
            if wait > 0:
                time.sleep(wait)
            self.sock.send(self.make(size))  # as app.cluster.channels.Outbox sends


class Consumer:
    """The other end: takes payloads and says how old each one was (ms)."""

    def take(self, payload: np.ndarray) -> float:
        return (time.time() - float(np.frombuffer(payload[:8].tobytes(), np.float64)[0])) * 1e3

    def pull(self, address: str, count: int) -> list[float]:
        import zmq

        sock: Any = zmq.Context.instance().socket(zmq.PULL)
        sock.connect(address)
        ages = [self.take(np.frombuffer(sock.recv(), np.uint8)) for _ in range(count)]
        sock.close()
        return ages


def transports(count: int, size: int, rate_hz: float) -> dict[str, dict[str, float]]:
    """One hop between two actors Ray placed, `count` payloads of `size` bytes at `rate_hz`:
    over Ray's actor calls (the producer's result handed to the consumer by reference) and
    over a ZeroMQ PUSH/PULL socket between the same two actors (as the cameras' results go
    to the fitter). Age p50 / p99 ms at the consumer, and CPU seconds of this machine
    (all its processes, Ray's included) per thousand payloads."""
    import ray

    out = {}
    producer: Any = ray.remote(Producer).options(num_cpus=0).remote()
    consumer: Any = ray.remote(Consumer).options(num_cpus=0).remote()
    ray.get(consumer.take.remote(producer.make.remote(size)))
    for name in ("ray", "zmq"):
        cpu0 = machine_cpu_s()
        t0 = time.time()
        if name == "ray":
            ages_refs = []
            for k in range(count):
                wait = t0 + k / rate_hz - time.time()
                if wait > 0:
                    time.sleep(wait)
                ages_refs.append(consumer.take.remote(producer.make.remote(size)))
            ages = ray.get(ages_refs)
        else:
            address = ray.get(producer.bind.remote())
            pulled = consumer.pull.remote(address, count)
            time.sleep(0.2)  # the consumer connects before the first payload
            ray.get(producer.push.remote(count, size, rate_hz))
            ages = ray.get(pulled)
        cpu = machine_cpu_s() - cpu0
        out[name] = {"p50": pct(ages, 50), "p99": pct(ages, 99), "cpu_s_per_1000": cpu / count * 1e3}
    for actor in (producer, consumer):
        ray.kill(actor)
    return out


def machine_cpu_s() -> float:
    """CPU seconds every process of this machine has used since boot (/proc/stat: Ray's
    raylet, GCS and workers are no children of this process)."""
    with open("/proc/stat") as f:
        fields = f.readline().split()[1:]
    busy = sum(int(v) for i, v in enumerate(fields[:8]) if i not in (3, 4))  # not idle, iowait
    return busy / os.sysconf("SC_CLK_TCK")


def overhead_per_task_ms(cores: int, cluster_fps: float, cameras: int, camera_ms: float, fit_ms: float) -> float:
    """CPU ms that the cluster (Ray's processes, the channels, switching between the
    actors' processes) and the driver add per actor and frame set, from a run fed as fast
    as it went on this machine: the cores' time per frame set, less what the cameras and
    the fit cost alone, over the actors (one per camera and the fitter)."""
    spent_ms = cores * 1e3 / cluster_fps
    return max(0.0, spent_ms - (cameras * camera_ms + fit_ms)) / (cameras + 1)


def projection(camera_ms: float, fit_ms: float, overhead_ms: float, cores: int, cameras: int = 6) -> str:
    """How many machines of `cores` cores hold `cameras` cameras at 100 fps with posture on
    every frame, from the costs measured alone and what the cluster adds per actor."""
    period_ms = 1e3 / CAMERA_FPS
    camera_cores = cameras * (camera_ms + overhead_ms) / period_ms
    fit_cores = (fit_ms + overhead_ms) / period_ms
    lines = [
        f"  cameras: {cameras} x ({camera_ms:.1f} ms + {overhead_ms:.1f} ms cluster) a frame at {CAMERA_FPS:g} fps "
        f"= {camera_cores:.2f} cores",
        f"  fit:     {fit_ms:.1f} ms + {overhead_ms:.1f} ms cluster a frame set = {fit_cores:.2f} cores, "
        "on one machine (frames in order)",
    ]
    camera_machines = math.ceil(camera_cores / cores)
    if fit_ms <= period_ms:
        total = math.ceil((camera_cores + fit_cores) / cores)
        lines.append(
            f"  -> {max(total, camera_machines)} machine(s) of {cores} cores ({camera_machines} for the cameras "
            "alone), if what the cluster adds stays what it is here"
        )
    else:
        every = math.ceil(fit_ms / period_ms)
        lines.append(
            f"  -> not by adding machines: one fit takes {fit_ms:.1f} ms, more than the {period_ms:g} ms between "
            f"frame sets, and the fit of one performer runs its frames in order on one machine. The cameras "
            f"alone need {camera_machines} machine(s); posture on every frame needs a fit under {period_ms:g} ms "
            f"(the fit's compiled kernels on more cores, or a cheaper profile); at this cost about every "
            f"{every}th frame"
        )
    return "\n".join(lines)


def main() -> None:
    passive_openmp_threads()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=400, help="frame sets per run (from the start of the runway)")
    ap.add_argument("--cameras", type=int, nargs="*", default=[2, 4, 6], choices=sorted(RIGS))
    ap.add_argument("--profile", default="paper", help="estimator profile (name or YAML file)")
    ap.add_argument("--window", type=int, default=6, help="frame sets in flight in the cluster")
    ap.add_argument(
        "--dictionary",
        choices=["runway", "large"],
        default="runway",
        help="the runway's own (rehearsals of its choreography) or bench-live's of about 4,000 prototypes "
        "(its motions are not the runway's: it measures the cost of a dictionary that size, not accuracy)",
    )
    ap.add_argument("--transport-payloads", type=int, default=3000, help="payloads in the transport comparison")
    ap.add_argument("--transport-bytes", type=int, default=1000, help="bytes a payload (about a camera-frame's)")
    ap.add_argument("--transport-rate", type=float, default=600.0, help="payloads a second")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    print(f"compiled: {describe_runtime(compiled_runtime())}")
    stage = runway_stage(get_settings().cache_dir, echo=log)
    if args.dictionary == "large":
        path = large_dictionary(stage.body, get_settings().cache_dir / "bench" / "dictionary_live_large.npz")
    else:
        path = stage.dictionary_path
    dictionary = PostureDictionary.load(path)
    cfg = load_profile(args.profile).config.model_copy(update={"posture_every": 1})
    n_bg = cfg.silhouette.background_frames
    names = stage.cameras.names
    backgrounds = {n: read_frames(stage.background(n), n_bg) for n in names}
    frames = {n: read_frames(stage.video(n), args.frames) for n in names}
    count = min(args.frames, len(frames[names[0]]))
    index = SearchIndex.build(stage.body, dictionary, cfg)
    import ray

    from app.cluster.runner import connect

    info = connect("auto")
    print(f"ray {ray.__version__}: {info['nodes']} node(s), {info['cpus']:g} CPUs (a local cluster on this machine)")
    print(
        f"\nrunway footage, frames 0-{count - 1}, profile {args.profile}, posture every frame, "
        f"{dictionary.num_prototypes} prototypes"
    )
    results: dict[str, Any] = {"machine": machine(), "profile": args.profile, "frames": count, "rigs": {}}
    for n in args.cameras:
        cams = stage.cameras.subset(RIGS[n])
        run_args = (stage.body, dictionary, cams, cfg, {c: backgrounds[c] for c in cams.names}, index)
        log(f"bench cluster: {n} cameras, single process ...")
        single, reference = single_process(run_args, frames, count)
        log(f"bench cluster: {n} cameras, cluster ...")
        footage = {c: stage.video(c) for c in cams.names}
        fps, hops, payload, missed, estimates = cluster_runs(run_args, footage, count, args.window)
        equal = sum(e is not None and same_estimates(e, r) for e, r in zip(estimates, reference, strict=True))
        areas = sorted({r.area for r in reference if r.area is not None})
        results["rigs"][n] = {"single_fps": single, "cluster_fps": fps, "hops_ms": hops, "missed": missed}
        results["rigs"][n]["equal_estimates"] = equal
        results["rigs"][n]["payload_bytes"] = {"mean": float(np.mean(payload)), "max": int(max(payload))}
        print(f"{n} cameras: cluster {fps:.1f} frame sets/s, single process {single:.1f} (x{fps / single:.2f})")
        print(
            f"  estimates equal to the single process's on {equal} of {count} frame sets "
            f"(areas she was in: {', '.join(areas)})"
        )
        print(
            "  hops at half that rate, p50 / p99 ms: "
            + ", ".join(f"{k} {a:.1f} / {b:.1f}" for k, (a, b) in hops.items())
        )
        print(
            f"  payload per camera-frame: mean {np.mean(payload):.0f} B, max {max(payload)} B; "
            f"frame sets missing a camera: {missed}"
        )
    log("bench cluster: transports ...")
    hop = transports(args.transport_payloads, args.transport_bytes, args.transport_rate)
    results["transports"] = hop
    print(
        f"\none hop between two actors, {args.transport_payloads} payloads of {args.transport_bytes} B at "
        f"{args.transport_rate:g} a second (six cameras at 100 fps), age at the receiver p50 / p99 ms, "
        "CPU s of the machine per 1,000:"
    )
    for name, label in (("ray", "Ray actor calls"), ("zmq", "ZeroMQ PUSH/PULL")):
        h = hop[name]
        print(f"  {label:18s} {h['p50']:.2f} / {h['p99']:.2f} ms, {h['cpu_s_per_1000']:.2f} CPU s")
    log("bench cluster: costs alone ...")
    run_args = (stage.body, dictionary, stage.cameras, cfg, backgrounds, index)
    camera_ms, fit_ms, stages = costs_alone(run_args, {c: stage.video(c) for c in names}, count)
    results["camera_ms"], results["fit_ms"], results["posture_ms"] = camera_ms, fit_ms, stages
    cores = os.cpu_count() or 1
    print(
        f"\ncosts alone (6 cameras, frames 0-{count - 1}): a camera-frame {camera_ms:.1f} ms (decode, foreground, "
        f"tracking); a fit {fit_ms:.1f} ms a frame set (posture p50 {stages['posture p50']:.1f}, "
        f"p99 {stage_fmt(stages['posture p99'])} ms)"
    )
    widest = max(results["rigs"])
    overhead = overhead_per_task_ms(cores, results["rigs"][widest]["cluster_fps"], widest, camera_ms, fit_ms)
    results["ray_overhead_ms_per_call"] = overhead
    print(
        f"what the cluster adds (its processes, the channels, the driver), from the {widest}-camera run: "
        f"{overhead:.1f} ms of CPU an actor and frame set ({cores} cores / its frame sets per second, less "
        f"the costs alone, over {widest + 1} actors)"
    )
    print("projection, six cameras at 100 fps, posture on every frame:")
    print(projection(camera_ms, fit_ms, overhead, cores))
    print(f"machine at the end: {machine()}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


def stage_fmt(v: float) -> str:
    return "-" if math.isnan(v) else f"{v:.1f}"


if __name__ == "__main__":
    main()
