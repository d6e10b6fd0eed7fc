"""`make bench`: the speed table of issue 4, every figure next to its baseline from the same run.

    .venv/bin/python bench/run.py [--quick] [--json OUT.json] [--rows ad]

Prints the machine (CPU, cores, load before and after) and one table:
  a. silhouettes rendered and scored per second: fused raster vs raster masks + matcher vs
     pyrender (OSMesa) masks + matcher, same 2000-face body and 60 candidates, 3 resolutions;
     and at 320x240 what one view costs on one thread: projection, fill, matching, and
     what the contour term (search.contour_weight) does to the views per second;
  b. posture estimation per frame (p50/p95/p99 ms), 2 cameras, n = 60, t = 3, k = 3,
     +-4 px, posture on every frame; baseline: the same with the unfused renderer path;
     and configs/ablations/arms.yaml's arm recombination, the best profile
     (configs/profiles/best.yaml), configs/ablations/gated.yaml (version 2's steps beyond
     the dictionary only where the winner is in doubt) and configs/ablations/carried.yaml
     (the arms carried at any posture interval) against configs/ablations/outlines.yaml,
     each mean also against the paper profile's;
  c. tracking per camera-frame and foreground per frame (ms);
  d. end to end: real-time factor (frames processed per second / 100, frames preloaded)
     with posture every 4th frame and every frame, as `vfs estimate` runs it
     (`app.schedule.thread_plan`), with each of its plans: one update() after the other,
     the frames after the one being fitted observed in a thread, or in a second process
     (`app/observing.py`); the median of 3 interleaved rounds with their range; the mean
     time per frame of each half (beside each other, and one after the other); and,
     every frame, the fitting half on one thread alone, beside a compiled loop that holds
     no GIL, and beside the observing half;
  e. scaling of the posture stage with cameras (2, 4, 6), dictionary size and n;
  f. dictionary build time for about 3600 input postures;
  g. candidate selection by d1 against numpy eq. 1, forward kinematics of one posture, and
     skinning a set of postures (compiled, against the same sums as numpy matmuls).
Footage, body and dictionaries are built once into $VFS_CACHE_DIR/bench (a few minutes).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from app.cache import cached_body
from app.console.settings import get_settings
from app.schedule import compiled_runtime, describe_runtime, passive_openmp_threads
from estimator.body import Body, Phenotype, decimate, skin
from estimator.camera import Area, Camera, CameraSet, look_at
from estimator.config import EstimatorConfig, load_config
from estimator.dictionary import PostureDictionary, build_dictionary
from estimator.frames import FrameSet
from estimator.pipeline import Pipeline
from estimator.posture.contour import observed_contour_distance
from estimator.posture.fit import PostureFitter
from estimator.posture.limbs import limb_chains, with_limb
from estimator.posture.render.fill import fill_bits
from estimator.posture.render.fused import FusedScorer, FusedViews, LimbFaces, match_shifts, project_into
from estimator.posture.render.gl import PyrenderRenderer
from estimator.posture.render.raster import RasterRenderer
from estimator.posture.scoring import PostureFit
from estimator.posture.similarity import best_shift_scores
from estimator.retarget import Motion
from estimator.skeleton import DEFAULT_POSTURE_JOINTS, matrix_from_quat_wxyz
from estimator.synth.scenario import GaitConfig, ProceduralConfig, Scenario, StepConfig, motion_for

#: Interleaved rounds of each plan of row d (the median is reported, with the range).
PLAN_ROUNDS = 3

ROWS: list[tuple[str, str, str, str]] = []  # (section, what, value, baseline / note)


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def row(section: str, what: str, value: str, note: str = "") -> None:
    ROWS.append((section, what, value, note))


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    return f"{cpu}, {os.cpu_count()} cores, load {load}, Python {platform.python_version()}"


# ---------------------------------------------------------------------------- assets

STEPS = [
    StepConfig(walk_to=[1.5, 1.6]),
    StepConfig(pose="hand_on_hip", hold_s=0.8),
    StepConfig(turn_deg=180),
    StepConfig(walk_to=[1.4, 0.8]),
    StepConfig(pose="arm_raised", hold_s=0.8),
]


def scenario(gait: GaitConfig, seed: int, duration: float | None, jitter: float = 0.0, gain: float = 1.0) -> Scenario:
    proc = ProceduralConfig(
        start=[1.5, 0.3], steps=STEPS, gait=gait, pose_gain=gain, pose_jitter_deg=jitter, pose_seed=seed
    )
    return Scenario.model_validate(
        {
            "name": f"bench_{seed}",
            "seed": seed,
            "duration_s": duration,
            "background_s": 0.5,
            "motion": {"procedural": proc.model_dump()},
            "stage": {"pairs": [0]},
        }
    )


def variations(body: Body, count: int) -> list[Motion]:
    rng = np.random.default_rng(7)
    out = []
    for i in range(count):
        gait = GaitConfig(
            speed_mps=float(rng.uniform(0.95, 1.25)),
            stride_s=float(rng.uniform(0.95, 1.15)),
            arm_swing_deg=float(rng.uniform(10, 20)),
        )
        sc = scenario(gait, 100 + i, None, jitter=3.0, gain=float(rng.uniform(0.85, 1.15)))
        out.append(motion_for(sc, body.skeleton, body.hb, Path(".")).resample(60.0))
    return out


def assets(cache: Path) -> tuple[Body, Path, PostureDictionary]:
    from app.synth import render_scenario

    body, _ = cached_body(cache.parent, Phenotype())
    clip = cache / "clip"
    if not (clip / "ground_truth.jsonl").is_file():
        log("bench: rendering the 4-second test clip once ...")
        render_scenario(scenario(GaitConfig(), 11, 4.0), Path("."), body, clip)
    dpath = cache / "dictionary.npz"
    if not dpath.is_file():
        d = build_dictionary(body.skeleton, variations(body, 3), DEFAULT_POSTURE_JOINTS, math.radians(7.0))
        d.save(dpath)
    return body, clip, PostureDictionary.load(dpath)


def clip_frames(clip: Path) -> tuple[CameraSet, dict[str, list[np.ndarray]], dict[str, list[np.ndarray]]]:
    from app.video import read_frames

    cams = CameraSet.load(clip / "cameras.json")
    bgs = {c.name: read_frames(clip / f"background_{c.name}.mkv", 30) for c in cams.cameras}
    videos = {c.name: read_frames(clip / f"{c.name}.mkv") for c in cams.cameras}
    return cams, bgs, videos


def shared_dictionary(body: Body, mocap: Path) -> PostureDictionary:
    """All shared BVH recordings at 60 fps, 7 degrees (as `vfs dictionary build`)."""
    from estimator.bvh import read_bvh
    from estimator.retarget import retarget

    path = get_settings().cache_dir / "bench" / "dictionary_shared.npz"
    if not path.is_file():
        motions = [retarget(read_bvh(f), body.skeleton).resample(60.0) for f in sorted(mocap.rglob("*.bvh"))]
        build_dictionary(body.skeleton, motions, DEFAULT_POSTURE_JOINTS, math.radians(7.0)).save(path)
    return PostureDictionary.load(path)


def run_clip(pipe: Pipeline, videos: dict[str, list[np.ndarray]], fps: float) -> tuple[list[dict], float]:
    pipe.reset()
    timings = []
    t0 = time.perf_counter()
    n = len(next(iter(videos.values())))
    for f in range(n):
        e = pipe.update(FrameSet(f, f / fps, {k: v[f] for k, v in videos.items()}))
        if e.posture_estimated:
            timings.append(e.timings_ms)
    return timings, n / (time.perf_counter() - t0)


@contextmanager
def timed_halves(pipe: Pipeline) -> Iterator[dict[str, float]]:
    """Inside the block, the seconds `pipe` spends in `observe`, `fit` and `finish` are
    summed into the dict yielded, and under "finished by fitter" the number of frames
    finished on the thread that fits (instance attributes shadow the methods, so `update`
    and `app.schedule.pipelined` are timed alike)."""
    halves = ("observe", "fit", "finish")
    busy = dict.fromkeys((*halves, "finished by fitter"), 0.0)
    fitter: list[threading.Thread] = []

    def timed(name: str) -> Callable[[Any], Any]:
        method = getattr(pipe, name)

        def run(arg: Any) -> Any:
            me = threading.current_thread()
            if name == "fit" and not fitter:
                fitter.append(me)
            a = time.perf_counter()
            try:
                return method(arg)
            finally:
                busy[name] += time.perf_counter() - a
                busy["finished by fitter"] += name == "finish" and bool(fitter) and me is fitter[0]

        return run

    for name in halves:
        setattr(pipe, name, timed(name))
    try:
        yield busy
    finally:
        for name in halves:
            delattr(pipe, name)


def run_clip_pipelined(pipe: Pipeline, videos: dict[str, list[np.ndarray]], fps: float, observer: Any) -> float:
    """Frames per second of `app.schedule.pipelined` over the preloaded clip."""
    from app.schedule import pipelined

    pipe.reset()
    n = len(next(iter(videos.values())))
    sets = (FrameSet(f, f / fps, {k: v[f] for k, v in videos.items()}) for f in range(n))
    t0 = time.perf_counter()
    for _ in pipelined(pipe, sets, observer):
        pass
    return n / (time.perf_counter() - t0)


def run_clip_observed_elsewhere(
    pipe: Pipeline, videos: dict[str, list[np.ndarray]], fps: float, observing: Any
) -> tuple[float, float]:
    """Frames per second of `app.observing.observed_elsewhere` over the preloaded clip, and
    the ms the observing process spent on the frames (foreground + tracking)."""
    from app.observing import observed_elsewhere

    n = len(next(iter(videos.values())))
    sets = (FrameSet(f, f / fps, {k: v[f] for k, v in videos.items()}) for f in range(n))
    observed = 0.0
    t0 = time.perf_counter()
    for e in observed_elsewhere(pipe, sets, observing):
        observed += e.timings_ms["foreground"] + e.timings_ms["tracking"]
    return n / (time.perf_counter() - t0), observed


@njit(nogil=True, cache=True)
def _stream(a: np.ndarray) -> float:
    """One pass over `a` that reads and writes it, compiled, without the GIL."""
    for i in range(a.size):
        a[i] = a[i] * np.float32(0.999) + np.float32(1.0)
    return float(a[0])


def fit_beside(pipe: Pipeline, observations: list[Any], beside: Callable[[], object] | None) -> float:
    """Mean ms per frame of `pipe.fit` over `observations` (the same work each time: the
    pipeline is reset first) on this thread, while another thread calls `beside` over and
    over (None: nothing)."""
    stop = threading.Event()

    def keep_busy(load: Callable[[], object]) -> None:
        while not stop.is_set():
            load()

    other = None if beside is None else threading.Thread(target=keep_busy, args=(beside,))
    if other is not None:
        other.start()
    try:
        pipe.reset()
        t = time.perf_counter()
        for o in observations:
            pipe.fit(o)
        return (time.perf_counter() - t) / len(observations) * 1e3
    finally:
        stop.set()
        if other is not None:
            other.join()


def what_slows_the_fit(pipe: Pipeline, other: Pipeline, videos: dict[str, list[np.ndarray]], fps: float) -> str:
    """The fitting half alone, beside a compiled loop that holds no GIL (streaming over
    2.4 MB, two backgrounds' worth: the cores and the memory shared) and beside the
    observing half (which also takes the GIL for its Python): each the least of 3
    interleaved rounds, so that the box's swings hit all three alike."""
    n = len(next(iter(videos.values())))
    sets = [FrameSet(f, f / fps, {k: v[f] for k, v in videos.items()}) for f in range(n)]
    pipe.reset()
    observations = [pipe.observe(fs) for fs in sets]
    memory = np.ones(600_000, np.float32)
    frames: Iterator[FrameSet] = iter(())

    def observe_next() -> None:
        nonlocal frames
        fs = next(frames, None)
        if fs is None:
            other.reset()
            frames = iter(sets)
            return
        other.observe(fs)

    loads: dict[str, Callable[[], object] | None] = {
        "alone": None,
        "no-GIL loop beside": partial(_stream, memory),
        "observing beside": observe_next,
    }
    best = dict.fromkeys(loads, math.inf)
    for _ in range(3):
        for name, load in loads.items():
            best[name] = min(best[name], fit_beside(pipe, observations, load))
    return ", ".join(f"{k} {v:.1f}" for k, v in best.items()) + " ms"


def pct(values: list[float]) -> str:
    p = np.percentile(values, [50, 95, 99])
    return f"p50 {p[0]:.1f} / p95 {p[1]:.1f} / p99 {p[2]:.1f} ms"


# ---------------------------------------------------------------------------- sections


def per_second(fn: Callable[[], object], reps: int, batch: int = 60) -> float:
    """Candidate-views per second of `fn` (one call = `batch` views), after one warm-up."""
    fn()
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    return batch * reps / (time.perf_counter() - t)


def masks_then_match(
    renderer: RasterRenderer | PyrenderRenderer,
    world: np.ndarray,
    cam: Camera,
    scale: float,
    roi: tuple[int, int, int, int],
    obs: np.ndarray,
    s: int,
) -> object:
    return best_shift_scores(renderer.render(world, cam, scale, roi), obs, s)


@njit(cache=True, nogil=True)
def project_per_vertex(
    verts: np.ndarray, yaw: float, offset: np.ndarray, cam: np.ndarray, roi_xy: np.ndarray, out: np.ndarray
) -> None:
    """The projection `fused.project_into` replaced (commit d47c708's), kept as row a's
    baseline for it: vertices (V, 3) one at a time, Python's error model (a zero check per
    division), pixels into `out` (V, 2)."""
    c, s = np.cos(yaw), np.sin(yaw)
    fx, fy, cx, cy, skew = cam[12], cam[13], cam[14], cam[15], cam[16]
    k1, k2, p1, p2, k3 = cam[17], cam[18], cam[19], cam[20], cam[21]
    sc = cam[22]
    x0, y0 = np.float32(roi_xy[0]), np.float32(roi_xy[1])
    for i in range(verts.shape[0]):
        bx, by, bz = np.float64(verts[i, 0]), np.float64(verts[i, 1]), np.float64(verts[i, 2])
        wx = c * bx + s * bz + offset[0]
        wy = by + offset[1]
        wz = -s * bx + c * bz + offset[2]
        X = cam[0] * wx + cam[1] * wy + cam[2] * wz + cam[9]
        Y = cam[3] * wx + cam[4] * wy + cam[5] * wz + cam[10]
        Z = cam[6] * wx + cam[7] * wy + cam[8] * wz + cam[11]
        if Z <= 1e-6:
            out[i, 0] = np.nan
            out[i, 1] = np.nan
            continue
        x, y = X / Z, Y / Z
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        u = fx * xd + skew * yd + cx
        v = fy * yd + cy
        out[i, 0] = np.float32((u + 0.5) * sc - 0.5) - x0
        out[i, 1] = np.float32((v + 0.5) * sc - 0.5) - y0


@njit(cache=True, nogil=True)
def fill_triangles(px: np.ndarray, faces: np.ndarray, bits: np.ndarray, width: int) -> None:
    """The fill `estimator/posture/render/fill.py` replaced (commit d47c708's `fill_bits`), kept as
    row a's baseline for it: every front-facing triangle on its own, each pixel centre of
    its box tested against its three edges without a branch, a row within one word
    gathered in a register. `px` (2, V) as `fill_bits` reads it."""
    H = bits.shape[0]
    W = width
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay = px[0, a], px[1, a]
        bx, by = px[0, b], px[1, b]
        cx, cy = px[0, c], px[1, c]
        e0x, e0y = bx - ax, by - ay
        e1x, e1y = cx - bx, cy - by
        e2x, e2y = ax - cx, ay - cy
        area = e0x * (cy - ay) - e0y * (cx - ax)
        if not area > 0.0:
            # Also skips triangles with a vertex behind the camera (NaN). Only triangles
            # wound one way on screen: on the body's surface every line of sight through
            # the silhouette crosses one of each, so the union is the same
            # (tests/test_render.py) at half the work.
            continue
        x0 = max(int(np.ceil(min(ax, bx, cx))), 0)
        x1 = min(int(np.floor(max(ax, bx, cx))), W - 1)
        y0 = max(int(np.ceil(min(ay, by, cy))), 0)
        y1 = min(int(np.floor(max(ay, by, cy))), H - 1)
        if x0 > x1 or y0 > y1:
            continue
        word = x0 >> 6
        one_word = word == x1 >> 6
        for y in range(y0, y1 + 1):
            r0 = e0x * (y - ay)
            r1 = e1x * (y - by)
            r2 = e2x * (y - cy)
            if one_word:
                row = np.uint64(0)
                for x in range(x0, x1 + 1):
                    inside = (r0 - e0y * (x - ax) >= 0) & (r1 - e1y * (x - bx) >= 0) & (r2 - e2y * (x - cx) >= 0)
                    row |= np.uint64(inside) << np.uint64(x & 63)
                bits[y, word] |= row
                continue
            for x in range(x0, x1 + 1):
                inside = (r0 - e0y * (x - ax) >= 0) & (r1 - e1y * (x - bx) >= 0) & (r2 - e2y * (x - cx) >= 0)
                bits[y, x >> 6] |= np.uint64(inside) << np.uint64(x & 63)


@njit(cache=True)
def _view_stages(
    proto_verts: np.ndarray,
    protos: np.ndarray,
    offsets: np.ndarray,
    faces: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray],
    cam: np.ndarray,
    roi: np.ndarray,
    obs_shifted: np.ndarray,
    obs_total: float,
    s: int,
    stages: int,
    proto_rows: np.ndarray,
) -> float:
    """The fused scorer's per-view work on one thread, up to `stages` (1: projection,
    2: and the fill, 3: and the matching; 4: projection and the per-triangle fill; 5: the
    projection a vertex at a time, from `proto_rows` (P, V, 3)), over every candidate; a
    checksum so that nothing is optimised away."""
    W, H = roi[2], roi[3]
    px = np.empty((2, proto_verts.shape[2]), np.float32)
    total = 0.0
    if stages == 5:
        rows = np.empty((proto_verts.shape[2], 2), np.float32)
        for b in range(protos.shape[0]):
            project_per_vertex(proto_rows[protos[b]], 0.0, offsets[b], cam, roi[:2], rows)
            total += rows[0, 0]
        return total
    for b in range(protos.shape[0]):
        project_into(proto_verts[protos[b]], 0.0, offsets[b], cam, roi[:2], px)
        total += px[0, 0]
        if stages >= 2:
            bits = np.zeros((H, (W + 63) // 64), np.uint64)
            if stages == 4:
                fill_triangles(px, faces, bits, W)
            else:
                fill_bits(px, faces, edges[0], edges[1], edges[2], bits, W)
            total += float(bits[H // 2, 0] & np.uint64(1))
            if stages == 3:
                total += match_shifts(bits, obs_shifted, obs_total, float(W * H), s, 0)[0]
    return total


def view_stage_us(
    fused: FusedScorer, views: FusedViews, protos: np.ndarray, offsets: np.ndarray, reps: int
) -> list[float]:
    """Microseconds per view on one thread: projection, fill, matching (each from the
    difference of running one more stage), the per-triangle fill and the projection a
    vertex at a time (the baselines). Each stage's time is the least of 7 rounds, the
    stages taking turns, so that a busy moment of the machine does not land on one."""
    e = fused.edges
    args = (fused.proto_xyz, protos.astype(np.int64), offsets, fused.faces, (e.ends, e.faces, e.signs))
    rest = (views.cams[0], views.rois[0], views.obs_shifted[0], float(views.obs_totals[0]), views.shift_px)
    proto_rows = np.ascontiguousarray(fused.proto_xyz.transpose(0, 2, 1))  # (P, V, 3), as before
    cum = [math.inf] * 5
    for stages in (1, 2, 3, 4, 5):
        _view_stages(*args, *rest, stages, proto_rows)
    for _ in range(7):
        for k, stages in enumerate((1, 2, 3, 4, 5)):
            t = time.perf_counter()
            for _ in range(reps):
                _view_stages(*args, *rest, stages, proto_rows)
            cum[k] = min(cum[k], (time.perf_counter() - t) / (reps * protos.size) * 1e6)
    return [cum[0], cum[1] - cum[0], cum[2] - cum[1], cum[3] - cum[0], cum[4]]


def bench_throughput(body: Body, dictionary: PostureDictionary, quick: bool) -> None:
    from estimator.posture.index import prototype_vertices
    from estimator.synth.stage import StageSpec, build_rig

    cam = build_rig(StageSpec(pairs=(0,))).camera("cam0")
    rng = np.random.default_rng(0)
    protos = rng.choice(dictionary.num_prototypes, 60, replace=dictionary.num_prototypes < 60)
    local = prototype_vertices(body, dictionary)
    offsets = np.stack([np.full(60, 1.5), dictionary.root_height[protos], np.full(60, 1.4)], axis=1)
    world = (local[protos] + offsets[:, None]).astype(np.float32)
    raster, gl = RasterRenderer(body.match.faces), PyrenderRenderer(body.match.faces)
    fused = FusedScorer(body.match.faces, local)
    reps = 3 if quick else 10
    for scale in (0.25, 0.5, 1.0):
        W, H = round(640 * scale), round(480 * scale)
        full = raster.render(world[:1], cam, scale, (0, 0, W, H))[0]
        ys, xs = np.nonzero(full)
        m = int(40 * scale) + 4
        roi = (max(int(xs.min()) - m, 0), max(int(ys.min()) - m, 0), int(np.ptp(xs)) + 2 * m, int(np.ptp(ys)) + 2 * m)
        obs = raster.render(world[1:2], cam, scale, roi)[0].astype(bool)
        s = max(1, round(8 * scale))
        views = FusedScorer.views([cam], scale, [roi], [obs], s)
        f_rate = per_second(partial(fused.score, views, protos, np.zeros(60), offsets), reps)
        r_rate = per_second(partial(masks_then_match, raster, world, cam, scale, roi, obs, s), reps)
        g_rate = per_second(partial(masks_then_match, gl, world, cam, scale, roi, obs, s), max(1, reps // 3))
        label = f"{W}x{H} (window {roi[2]}x{roi[3]}, shifts +-{s})"
        row("a", f"fused raster, {label}", f"{f_rate:,.0f} views/s", f"{f_rate / g_rate:.0f}x pyrender")
        row("a", f"raster masks + matcher, {label}", f"{r_rate:,.0f} views/s", f"{r_rate / g_rate:.0f}x pyrender")
        row("a", f"pyrender (OSMesa) masks + matcher, {label}", f"{g_rate:,.0f} views/s", "baseline")
        if scale == 0.5:
            proj, fill, match, triangles, per_vertex = view_stage_us(fused, views, protos, offsets, reps)
            row(
                "a",
                f"fused raster per view on one thread, {label}",
                f"{proj + fill + match:.0f} us",
                f"projection {proj:.0f}, fill {fill:.0f}, matching {match:.0f} us",
            )
            row(
                "a",
                "  its fill from the outline against one triangle at a time (the fill before)",
                f"{fill:.1f} us",
                f"{triangles:.1f} us per triangle ({triangles / fill:.2f}x)",
            )
            row(
                "a",
                "  its projection in SIMD lanes against a vertex at a time (the projection before)",
                f"{proj:.1f} us",
                f"{per_vertex:.1f} us a vertex at a time ({per_vertex / proj:.2f}x)",
            )
            # The contour term (search.contour_weight), against the same views without it.
            tau = 8
            contour = ([observed_contour_distance(obs, tau)], tau, 0.5)
            views_c = FusedScorer.views([cam], scale, [roi], [obs], s, contour=contour)
            plain = per_second(partial(fused.score, views, protos, np.zeros(60), offsets), reps)
            with_c = per_second(partial(fused.score, views_c, protos, np.zeros(60), offsets), reps)
            pack = per_second(partial(FusedScorer.views, [cam], scale, [roi], [obs], s), 100 * reps, batch=1)
            pack_c = per_second(
                partial(FusedScorer.views, [cam], scale, [roi], [obs], s, contour=contour), 100 * reps, batch=1
            )
            row(
                "a",
                f"  with the contour term (search.contour_weight 0.5, contour_px {tau}; not the default)",
                f"{with_c:,.0f} views/s",
                f"{plain / with_c:.2f}x the time of {plain:,.0f} without; packing a view "
                f"{1e6 / pack_c:.0f} us against {1e6 / pack:.0f}",
            )
            # An arm's variants (the steps beyond the dictionary): the rest of the body
            # filled once per camera, against each variant filled whole.
            chain = limb_chains(body.skeleton)[0]
            rows = with_limb(dictionary.rotations[protos[0]], dictionary.rotations[protos], chain)
            arm_verts = skin(body.match, body.skeleton, matrix_from_quat_wxyz(rows), np.zeros((60, 3)))
            fused_arm = FusedScorer(body.match.faces, arm_verts)
            limb = LimbFaces.of(body.match.faces, np.any(body.match.weights[:, chain] != 0, axis=1))
            same = np.repeat(offsets[:1], 60, axis=0)
            whole = per_second(partial(fused_arm.score, views_c, np.arange(60), np.zeros(60), same), reps)
            by_arm = per_second(partial(fused_arm.score, views_c, np.arange(60), np.zeros(60), same, limb), reps)
            row(
                "a",
                f"  an arm's variants drawn by the arm ({limb.moving.shape[0]} of {body.match.num_faces} faces), "
                "with the contour term",
                f"{by_arm:,.0f} views/s",
                f"{whole / by_arm:.2f}x the time of {whole:,.0f} drawn whole",
            )
            # The option of drawing candidates with the matching mesh decimated further.
            coarse = decimate(body.match, 1000)
            fused_c = FusedScorer(coarse.faces, prototype_vertices(body, dictionary, mesh=coarse))
            proj, fill, match, _, _ = view_stage_us(fused_c, views, protos, offsets, reps)
            row(
                "a",
                f"the same with a {coarse.num_faces}-face mesh (search.matching_faces: 1000; not the default)",
                f"{proj + fill + match:.0f} us",
                f"projection {proj:.0f}, fill {fill:.0f}, matching {match:.0f} us",
            )
        log(f"bench a: {label} done")


def bench_pipeline(body: Body, clip: Path, dictionary: PostureDictionary) -> None:
    """As `vfs estimate` runs it: one thread per camera for foreground and tracking,
    OpenCV's own pool off (`opencv_pool_off`)."""
    from app.schedule import opencv_pool_off

    with opencv_pool_off(), ThreadPoolExecutor(max_workers=2, thread_name_prefix="camera") as pool:
        _bench_pipeline(body, clip, dictionary, pool.map)


def _bench_pipeline(
    body: Body, clip: Path, dictionary: PostureDictionary, map_cameras: Callable[..., Iterable[Any]]
) -> None:
    cams, bgs, videos = clip_frames(clip)
    fps = cams.cameras[0].fps
    dictionaries = [("procedural", dictionary)]
    shared = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mocap"
    if shared.is_dir():
        dictionaries.append(("shared recordings", shared_dictionary(body, shared)))
    else:
        row("b", "posture per frame, shared-recordings dictionary", "skipped", f"no {shared}")
    fused_cfg = EstimatorConfig(posture_every=1)
    unfused_cfg = EstimatorConfig.model_validate({"posture_every": 1, "search": {"fused": False}})
    # Every kernel the rows run compiled (or loaded from the cache) before any is timed: a
    # cold cache would put seconds of compiling into the first row's mean.
    repo = Path(__file__).resolve().parents[1]
    warm = {k: v[:10] for k, v in videos.items()}
    for cfg in (unfused_cfg, load_config(repo / "configs" / "profiles" / "best.yaml")):
        every_frame = cfg.model_copy(update={"posture_every": 1})
        run_clip(Pipeline(body, dictionary, cams, every_frame, bgs, map_cameras), warm, fps)
    default_timings: list[dict] = []
    paper_mean = math.nan  # the paper profile's posture frame (fused, procedural dictionary)
    for name, d in dictionaries:
        results = {}
        for label, cfg in (("fused (default)", fused_cfg), ("unfused raster (baseline)", unfused_cfg)):
            pipe = Pipeline(body, d, cams, cfg, bgs, map_cameras)
            timings, _ = run_clip(pipe, videos, fps)
            results[label] = timings
            log(f"bench b: {name} dictionary, {label} done")
        base = np.median([t["posture"] for t in results["unfused raster (baseline)"]])
        for label, timings in results.items():
            post = [t["posture"] for t in timings]
            what = f"posture per frame, {label}, {name} dictionary ({d.num_prototypes} prototypes)"
            row("b", what, pct(post), f"{base / np.median(post):.1f}x baseline p50")
        if not default_timings:
            default_timings = results["fused (default)"]
            paper_mean = float(np.mean([t["posture"] for t in default_timings]))
    # Beyond the paper: the outlines' settings, and those with arm recombination and blending, against them.
    files = {
        "outlines": "ablations/outlines.yaml",
        "with arm recombination": "ablations/arms.yaml",
        "with blending, arm recombination, the dictionary's arms, the searched start and the arms carried between "
        "consecutive posture frames (the best profile)": "profiles/best.yaml",
        "the best profile's version 2 (no arms carried) only where the winner is in doubt": "ablations/gated.yaml",
        "the best profile with its arms carried at any posture interval": "ablations/carried.yaml",
    }
    beyond = {}
    for label, file in files.items():
        cfg = load_config(repo / "configs" / file).model_copy(update={"posture_every": 1})
        beyond[label], _ = run_clip(Pipeline(body, dictionary, cams, cfg, bgs, map_cameras), videos, fps)
        log(f"bench b: configs/{file} done")
    base = np.median([t["posture"] for t in beyond["outlines"]])
    for label, file in files.items():
        post = [t["posture"] for t in beyond[label]]
        what = f"posture per frame, configs/{file} ({label}), procedural dictionary"
        # The mean too: where the steps beyond the dictionary run only on some frames, the
        # median hides them, and the mean is what a show's fit must keep up with.
        mean = float(np.mean(post))
        row(
            "b",
            what,
            pct(post),
            f"{np.median(post) / base:.2f}x the outlines' p50; mean {mean:.1f} ms, {mean / paper_mean:.2f}x the "
            "paper profile's mean",
        )
    t = default_timings
    C = len(cams.cameras)
    row("c", "tracking per camera-frame", pct([x["tracking"] / C for x in t]))
    row("c", "foreground per frame (2 cameras)", pct([x["foreground"] for x in t]))
    row("c", "position per frame", pct([x["position"] for x in t]))
    row("c", "smoothing per frame", pct([x["smoothing"] for x in t]))
    from app.observing import ObservingProcess
    from app.schedule import numba_threads, thread_plan

    cpus = os.cpu_count() or 1
    for every in (4, 1):
        cfg = EstimatorConfig(posture_every=every)
        n = len(videos[cams.cameras[0].name])
        chosen = thread_plan(cpus, C)
        # One update() after the other, the cameras on a thread each, numba on every core.
        inline = Pipeline(body, dictionary, cams, cfg, bgs, map_cameras)
        # Pipelined: this frame fitted while the frames after it are observed, in a thread
        # of this process or in a second process (on two cores: numba on one thread, the
        # cameras one after the other).
        split = thread_plan(cpus, C, "thread")
        threaded = Pipeline(body, dictionary, cams, cfg, bgs, map_cameras if split.camera_threads > 1 else map)
        apart = Pipeline(body, dictionary, cams, cfg, bgs, map)
        rates: dict[str, list[float]] = {"inline": [], "thread": [], "process": []}
        with (
            ThreadPoolExecutor(max_workers=1) as observer,
            ObservingProcess(cams, cfg, bgs, camera_threads=split.camera_threads) as observing,
            timed_halves(threaded) as busy,
            timed_halves(apart) as busy_apart,
        ):
            observed_ms = 0.0
            for _ in range(PLAN_ROUNDS):  # interleaved, so that the box's swings hit all alike
                rates["inline"].append(run_clip(inline, videos, fps)[1])
                with numba_threads(split.numba_threads):
                    rates["thread"].append(run_clip_pipelined(threaded, videos, fps, observer))
                    rate, observed = run_clip_observed_elsewhere(apart, videos, fps, observing)
                    rates["process"].append(rate)
                    observed_ms += observed
        with numba_threads(split.numba_threads), timed_halves(threaded) as alone:  # one after the other
            run_clip(threaded, videos, fps)
        frames = PLAN_ROUNDS * n
        by_fitter = busy.pop("finished by fitter") / frames
        ms = {k: v / frames * 1e3 for k, v in busy.items()}
        ms_apart = {k: v / frames * 1e3 for k, v in busy_apart.items()}
        ms_alone = {k: v / n * 1e3 for k, v in alone.items()}
        median = {k: float(np.median(v)) / fps for k, v in rates.items()}
        spread = {k: f"{min(v) / fps:.2f}-{max(v) / fps:.2f}" for k, v in rates.items()}
        names = {"inline": "one update() after the other", "thread": "observing thread", "process": "observing process"}
        row(
            "d",
            f"end to end, posture every {every}, as vfs estimate runs it on {cpus} cores: {names[chosen.observe]}",
            f"{median[chosen.observe]:.2f} x real time",
            f"median of {PLAN_ROUNDS} interleaved rounds (range): "
            + "; ".join(f"{names[k]} {median[k]:.2f} x ({spread[k]})" for k in rates),
        )
        row(
            "d",
            "  mean ms per frame of each half",
            "",
            f"observing process: fit {ms_apart['fit']:.1f} + finish {ms_apart['finish']:.1f} here, observe "
            f"{observed_ms / frames:.1f} there; observing thread: fit {ms['fit']:.1f}, observe {ms['observe']:.1f}, "
            f"finish {ms['finish']:.1f} on the first free ({by_fitter:.0%} of frames on the fitting one); one after "
            f"the other on one thread: {ms_alone['fit']:.1f}, {ms_alone['observe']:.1f} + {ms_alone['finish']:.1f}",
        )
        if every == 1:
            with numba_threads(split.numba_threads):
                slows = what_slows_the_fit(threaded, Pipeline(body, dictionary, cams, cfg, bgs, map), videos, fps)
            row("d", "  the fitting half per frame, least of 3 rounds", "", slows)
    log("bench c/d done")


def ring_cameras(n: int, target: np.ndarray) -> list[Camera]:
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        centre = target + np.array([4.0 * np.sin(a), 1.1, -4.0 * np.cos(a)])
        R, t = look_at(centre, target)
        cams.append(Camera(f"ring{i}", (640, 480), 100.0, K, np.zeros(5), R, t))
    return cams


def posture_cost(body: Body, dictionary: PostureDictionary, cameras: list[Camera], n: int, frames: int) -> float:
    """Median ms of one posture search with `cameras` seeing the body from a ring."""
    g = np.array([1.5, body.hb, 1.5])
    cs = CameraSet(tuple(cameras), (Area("ring", tuple(c.name for c in cameras), (0.0, 3.0), (0.0, 3.0)),))
    bg = {c.name: np.zeros((480, 640), np.uint8) for c in cameras}
    cfg = EstimatorConfig.model_validate({"search": {"n_candidates": n}, "global_pass": {"every_s": 0.0}})
    pipe = Pipeline(body, dictionary, cs, cfg, bg)
    fitter = PostureFitter(cfg)
    raster = RasterRenderer(body.match.faces)
    from estimator.skeleton import matrix_from_quat_wxyz

    rng = np.random.default_rng(1)
    times = []
    for _ in range(frames):
        p = int(rng.integers(dictionary.num_prototypes))
        R = matrix_from_quat_wxyz(dictionary.rotations[p])[None]
        verts = skin(body.match, body.skeleton, R, np.array([[g[0], dictionary.root_height[p], g[2]]]))
        masks = {c.name: raster.render(verts, c, 1.0, (0, 0, 640, 480))[0].astype(bool) for c in cameras}
        previous = PostureFit(prototype=p, yaw=0.0, score=0.0, camera_scores={}, shifts_px={})
        t = time.perf_counter()
        fitter.estimate(pipe.frame_scorer(g, cs.areas[0], masks), previous, 0.0)
        times.append((time.perf_counter() - t) * 1e3)
    return float(np.median(times))


def bench_scaling(body: Body, quick: bool) -> None:
    frames = 10 if quick else 30
    target = np.array([1.5, 0.9, 1.5])
    pool = jittered_pool(body, 14)
    mid = build_dictionary(body.skeleton, first_poses(pool, 2000), DEFAULT_POSTURE_JOINTS, math.radians(12.0))
    base = None
    for n_cams in (2, 4, 6):
        ms = posture_cost(body, mid, ring_cameras(n_cams, target), 60, frames)
        base = base or ms
        row(
            "e",
            f"{n_cams} cameras (n = 60, {mid.num_prototypes} prototypes)",
            f"{ms:.1f} ms",
            f"{ms / base:.2f}x the 2-camera cost",
        )
    base = None
    two = ring_cameras(2, target)
    for n in (60, 120, 240):
        ms = posture_cost(body, mid, two, n, frames)
        base = base or ms
        row("e", f"n = {n} (2 cameras)", f"{ms:.1f} ms", f"{ms / base:.2f}x the n = 60 cost")
    base = None
    for size in (500, 2000, 5000):
        t = time.perf_counter()
        d = build_dictionary(body.skeleton, first_poses(pool, size), DEFAULT_POSTURE_JOINTS, math.radians(12.0))
        log(f"bench e: dictionary of {d.num_prototypes} built in {time.perf_counter() - t:.0f} s")
        ms = posture_cost(body, d, two, 60, frames)
        base = base or ms
        label = f"dictionary of {d.num_prototypes} prototypes (2 cameras, n = 60)"
        row("e", label, f"{ms:.1f} ms", f"{ms / base:.2f}x the smallest")


def jittered_pool(body: Body, count: int) -> list[Motion]:
    """Procedural performances with every joint jittered per frame (6 degrees rms per
    axis), so that nearly every frame is its own prototype at 12 degrees: dictionaries of a
    chosen size for the scaling rows."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    out = []
    for m in variations(body, count):
        F, J = m.local_rotations.shape[:2]
        jitter = Rotation.from_rotvec(rng.normal(size=(F * J, 3)) * np.radians(6.0)).as_matrix().reshape(F, J, 3, 3)
        jitter[:, 0] = np.eye(3)
        rots = np.einsum("fjab,fjbc->fjac", m.local_rotations, jitter)
        out.append(Motion(rots, m.root_positions, m.frame_time, m.source))
    return out


def first_poses(pool: list[Motion], n: int) -> list[Motion]:
    out, left = [], n
    for m in pool:
        k = min(left, m.num_frames)
        out.append(Motion(m.local_rotations[:k], m.root_positions[:k], m.frame_time, m.source))
        left -= k
        if left == 0:
            break
    return out


def bench_dictionary(body: Body) -> None:
    motions = first_poses(variations(body, 10), 3600)
    n = sum(m.num_frames for m in motions)
    t = time.perf_counter()
    d = build_dictionary(body.skeleton, motions, DEFAULT_POSTURE_JOINTS, math.radians(7.0))
    row(
        "f",
        f"dictionary build, {n} postures at 60 fps",
        f"{time.perf_counter() - t:.1f} s",
        f"{d.num_prototypes} prototypes",
    )


def bench_selection(body: Body) -> None:
    """Candidate selection by d1 (compiled, early exit) against eq. 1 in numpy, and the
    forward kinematics of one posture (the pose stream's smoothed joints, every frame)."""
    import timeit

    from estimator.posture.search import near_postures
    from estimator.skeleton import d1, forward_kinematics, matrix_from_quat_wxyz

    v = np.random.default_rng(0).uniform(-np.pi, np.pi, (3000, 63)) * 0.3
    limit = math.radians(60.0)
    near_postures(v, 5, limit)
    new = min(timeit.repeat(lambda: near_postures(v, 5, limit), number=100, repeat=5)) * 10
    old = min(timeit.repeat(lambda: np.flatnonzero(d1(v, v[5]) < limit), number=100, repeat=5)) * 10
    row("g", "d1 candidate selection, 3000 prototypes", f"{new:.2f} ms", f"numpy eq. 1 (baseline) {old:.2f} ms")
    R = matrix_from_quat_wxyz(np.tile([1.0, 0, 0, 0], (1, body.skeleton.num_joints, 1)))
    root = np.zeros((1, 3))
    forward_kinematics(body.skeleton, R, root)
    fk = min(timeit.repeat(lambda: forward_kinematics(body.skeleton, R, root), number=1000, repeat=5))
    row("g", "forward kinematics of one posture", f"{fk:.3f} ms")
    # Skinning a set of postures beyond the dictionary (arm recombination: 31 per arm),
    # compiled, against the same sums as numpy matmuls (how estimator.body.skin wrote them before).
    from estimator.body import skin, skinning_transforms

    mesh = body.match
    rng = np.random.default_rng(1)
    rots = matrix_from_quat_wxyz(rng.normal(size=(31, body.skeleton.num_joints, 4)))
    roots = np.zeros((31, 3))

    def matmul_skin() -> np.ndarray:
        A, b = skinning_transforms(body.skeleton, rots, roots)
        M = np.concatenate([A, b[..., None]], axis=-1).reshape(31, -1, 12)
        Mv = np.matmul(mesh.weights, M).reshape(31, -1, 3, 4)
        return (Mv[..., :3] @ mesh.vertices[:, :, None])[..., 0] + Mv[..., 3]

    np.testing.assert_allclose(skin(mesh, body.skeleton, rots, roots), matmul_skin(), atol=1e-9)
    ours = min(timeit.repeat(lambda: skin(mesh, body.skeleton, rots, roots), number=20, repeat=5)) / 20 * 1e3
    base = min(timeit.repeat(matmul_skin, number=20, repeat=5)) / 20 * 1e3
    row(
        "g",
        f"skinning 31 postures, matching mesh ({len(mesh.vertices)} vertices)",
        f"{ours:.2f} ms",
        f"numpy matmuls (baseline) {base:.2f} ms",
    )


def main() -> None:
    passive_openmp_threads()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    ap.add_argument(
        "--rows", default="abcdefg", help="rows to run, e.g. 'ad' (default: all of abcdefg; b, c and d run together)"
    )
    args = ap.parse_args()
    unknown = set(args.rows) - set("abcdefg")
    if unknown:
        ap.error(f"--rows: no row {', '.join(sorted(unknown))}; the rows are a to g")
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    before = machine()
    cache = get_settings().cache_dir / "bench"
    cache.mkdir(parents=True, exist_ok=True)
    body, clip, dictionary = assets(cache)
    if "a" in args.rows:
        bench_throughput(body, dictionary, args.quick)
    if set("bcd") & set(args.rows):
        bench_pipeline(body, clip, dictionary)
    if "e" in args.rows:
        bench_scaling(body, args.quick)
    if "f" in args.rows:
        bench_dictionary(body)
    if "g" in args.rows:
        bench_selection(body)
    runtime = compiled_runtime()
    print(f"machine: {before}")
    print(f"after:   load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"compiled: {describe_runtime(runtime)}")
    w = [max(len(r[i]) for r in ROWS) for i in range(4)]
    for r in ROWS:
        print(f"{r[0]:<{w[0]}}  {r[1]:<{w[1]}}  {r[2]:<{w[2]}}  {r[3]}")
    if args.json:
        args.json.write_text(json.dumps({"machine": before, "compiled": runtime, "rows": ROWS}, indent=2) + "\n")


if __name__ == "__main__":
    main()
