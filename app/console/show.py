"""A running show: capture threads -> frame sets -> the estimator's Pipeline -> stream,
database, overlays and 3D view.

The show runs the estimator as `vfs estimate` does: its profile's settings, and the plan
of app/schedule.py (on two cores or more the cameras' foreground and tracking in a second
process over shared memory, the fit here). Its latency rule: it takes frame sets in order
while they are recent, and skips to the newest when it falls further behind than
`MAX_BACKLOG_S` (skipped sets are counted and shown). Before it skips, it lowers its
posture rate (`PostureRate`: every frame -> every 2nd -> every 4th) and raises it again
when there is room; the position is estimated on every frame set it takes.

One show thread owns all estimator state. It hands the show's motion over in batches at
most `flush_s` apart to a thread that writes them (app/console/motion_writer.py).
"""

from __future__ import annotations

import collections
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import cv2
import numpy as np

from app.cache import cached_index
from app.console.health import HealthMonitor
from app.console.motion_writer import MotionWriter
from app.console.outputs import OutputTarget, PoseSender
from app.console.pose_hub import LatestHub, frame_body, hello_message, message_prefix, take_message
from app.console.show_spec import LiveSourceSpec, RecordedSourceSpec, ShowSpec
from app.console.sources import (
    BACKGROUND_FRAMES,
    AssembledSet,
    CameraCapture,
    CaptureThread,
    FrameSetAssembler,
    FrameSource,
    LiveSource,
    PreloadedSource,
    SourceError,
    decoded_cache_file,
    first_frames,
    open_recorded,
    size_mismatch,
)
from app.console.store import Store
from app.heap import freeze_long_lived, thaw_long_lived
from app.records import estimate_record
from app.schedule import PostureRate, planned_pipeline, thread_plan, wait_until
from app.video import VIDEO_SUFFIXES, background_clip
from estimator.body import Body
from estimator.bump import BumpDetector, BumpState
from estimator.camera import CameraSet
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate, FrameSet

if TYPE_CHECKING:
    from app.cluster.live import ClusterRun

log = logging.getLogger(__name__)

#: Frame sets run through the pipeline (and forgotten) before a show says it runs: enough
#: for the performer to be found and the posture fit to run a few times, so that every
#: kernel has compiled; a few seconds warm, the compile itself with an empty cache.
WARM_UP_FRAME_SETS = 16
HEALTH_PERIOD_S = 1.0  # how often the health monitor samples the show
BUMP_CHECK_S = 1.0  # how often each camera's static background features are checked
BUMP_THRESHOLD_PX = 1.5


#: The latency rule: frame sets further behind the newest than this are skipped.
MAX_BACKLOG_S = 0.05


@dataclass(frozen=True)
class ShowFrame:
    """The newest processed frame set, for overlays and the 3D view."""

    images: dict[str, np.ndarray]
    estimate: Estimate
    record: dict[str, Any]
    capture_ts: float


@runtime_checkable
class PreviewSource(Protocol):
    """A camera whose images stay on its worker's machine (app/cluster/capture.py): a
    preview of an observed frame comes back now and then."""

    def newest_preview(self) -> tuple[int, np.ndarray] | None:
        """(frame set, (H, W) uint8 grey image) of the newest preview, or None before one."""
        ...


def background_clips(spec: LiveSourceSpec, cameras: CameraSet) -> dict[str, list[np.ndarray]]:
    """The empty-stage clips a live show names (the other cameras' backgrounds are taken
    where they are captured); SourceError names what is wrong."""
    names = set(cameras.names)
    if set(spec.devices) != names:
        raise SourceError(
            f"the source must name exactly the camera set's cameras {sorted(names)}; got {sorted(spec.devices)}"
        )
    backgrounds = {}
    for cam in cameras.cameras:
        if cam.name in spec.backgrounds:
            bg = Path(spec.backgrounds[cam.name])
            frames = first_frames(open_recorded(bg, cam.fps), BACKGROUND_FRAMES, str(bg))
            wrong = size_mismatch(frames[0], cam.size_wh, f"background {bg} is")
            if wrong:
                raise SourceError(f"camera {cam.name}: {wrong}")
            backgrounds[cam.name] = frames
    return backgrounds


def open_sources(
    spec: RecordedSourceSpec | LiveSourceSpec, cameras: CameraSet, decoded: Path | None = None
) -> tuple[dict[str, FrameSource], dict[str, list[np.ndarray]]]:
    """The show's sources and each camera's empty-stage frames; SourceError names what is
    wrong. `decoded`: a folder that keeps preloaded footage decoded, for the next show."""
    names = set(cameras.names)
    given = set(spec.paths if isinstance(spec, RecordedSourceSpec) else spec.devices)
    if given != names:
        raise SourceError(f"the source must name exactly the camera set's cameras {sorted(names)}; got {sorted(given)}")
    sources: dict[str, FrameSource] = {}
    backgrounds: dict[str, list[np.ndarray]] = {}
    try:
        for cam in cameras.cameras:
            if isinstance(spec, RecordedSourceSpec):
                path = Path(spec.paths[cam.name])
                if not path.exists():
                    raise SourceError(f"camera {cam.name}: footage {path} does not exist")
                src = open_recorded(path, cam.fps)
                bg_path = Path(spec.backgrounds[cam.name]) if cam.name in spec.backgrounds else None
                bg_path = bg_path or background_clip(path, cam.name)
                if bg_path is not None:
                    backgrounds[cam.name] = first_frames(
                        open_recorded(bg_path, cam.fps), BACKGROUND_FRAMES, str(bg_path)
                    )
                else:  # the stage must be empty at the start of the footage
                    backgrounds[cam.name] = first_frames(src, BACKGROUND_FRAMES, str(path))
                    src.rewind()
                if spec.preload:
                    src = PreloadedSource(
                        src, str(path), None if decoded is None else decoded_cache_file(decoded, path)
                    )
            else:
                src = LiveSource(spec.devices[cam.name], cam.fps)
                if cam.name in spec.backgrounds:  # the empty stage captured before
                    bg = Path(spec.backgrounds[cam.name])
                    backgrounds[cam.name] = first_frames(open_recorded(bg, cam.fps), BACKGROUND_FRAMES, str(bg))
                else:
                    backgrounds[cam.name] = first_frames(src, BACKGROUND_FRAMES, f"live camera {cam.name}")
            wrong = size_mismatch(backgrounds[cam.name][0], cam.size_wh)
            if wrong:
                raise SourceError(f"camera {cam.name}: {wrong}")
            sources[cam.name] = src
    except Exception:
        for s in sources.values():
            s.close()
        raise
    return sources, backgrounds


def probe_sources(spec: RecordedSourceSpec | LiveSourceSpec, cameras: CameraSet) -> dict[str, dict[str, Any]]:
    """Each camera's source opened and one frame read, before a show is made of them: per
    camera `ok`, the image `size` [w, h], the `error` in words (no such file, not a video, no
    frame, another size than the camera set's, a camera the set does not have) and a small
    JPEG `snapshot` (base64) of the frame it gave."""
    from concurrent.futures import ThreadPoolExecutor

    given = spec.paths if isinstance(spec, RecordedSourceSpec) else spec.devices
    names = sorted(set(given) | set(cameras.names))
    with ThreadPoolExecutor(max_workers=max(1, len(names))) as pool:  # a camera that does not answer waits alone
        return dict(zip(names, pool.map(lambda n: probe_camera(n, given, cameras, spec), names), strict=True))


def probe_camera(
    name: str, given: dict[str, str], cameras: CameraSet, spec: RecordedSourceSpec | LiveSourceSpec
) -> dict[str, Any]:
    """One camera's part of `probe_sources`."""
    import base64

    result: dict[str, Any] = {"ok": False, "size": None, "error": None, "snapshot": None}
    if name not in given:
        result["error"] = f"camera {name} of the camera set has no source"
        return result
    if name not in cameras.names:
        result["error"] = f"camera {name} is not in the camera set ({', '.join(cameras.names)})"
        return result
    cam = cameras.camera(name)
    try:
        if isinstance(spec, RecordedSourceSpec):
            path = Path(given[name])
            if not path.exists():
                raise SourceError(f"footage {path} does not exist")
            src: FrameSource = open_recorded(path, cam.fps)
        else:
            src = LiveSource(given[name], cam.fps)
        try:
            img = src.read()
        finally:
            src.close()
        if img is None:
            raise SourceError(f"{given[name]} gives no frame: is it a video (or an image folder)?")
    except (SourceError, cv2.error, OSError) as exc:
        result["error"] = str(exc)
        return result
    result["size"] = [int(img.shape[1]), int(img.shape[0])]
    result["error"] = size_mismatch(img, cam.size_wh)
    small = cv2.resize(img, (160, max(1, round(160 * img.shape[0] / img.shape[1]))))
    ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 70])
    result["snapshot"] = base64.b64encode(jpeg.tobytes()).decode() if ok else None
    result["ok"] = result["error"] is None
    return result


class TakeFeed:
    """The frame sets of one take, for `PlannedPipeline.estimates`: the assembler's sets (in
    order within the latency rule's backlog), until the footage loops (`next_take` goes
    on with the new one), ends, or the show is asked to stop (`ended`). The assembled set
    of each frame waits in `assembled` for the show to take it with its estimate. It is
    iterated in the pipeline's feeding thread (`app.observing.LiveFrameSets`)."""

    live = True

    def __init__(self, assembler: FrameSetAssembler, stop: threading.Event) -> None:
        self.assembler = assembler
        self.stop = stop
        self.assembled: dict[int, AssembledSet] = {}
        self.ended = False
        self.error: str | None = None
        self.take: int | None = None
        self._held: AssembledSet | None = None

    def __iter__(self) -> Iterator[FrameSet]:
        while not self.stop.is_set():
            got, self._held = self._held, None
            if got is None:
                got = self.assembler.next(timeout_s=0.5)
            if got is None:
                if self.assembler.ended():
                    errors = [f"{n}: {t.stats.error}" for n, t in self.assembler.threads.items() if t.stats.error]
                    self.error = "; ".join(errors) or None
                    self.ended = True
                    return
                continue
            if self.take is None:
                self.take = got.take
            if got.take != self.take:
                self._held = got  # the first set of the next take
                return
            self.assembled[got.frame_set.frame] = got
            yield got.frame_set
        self.ended = True

    def next_take(self) -> None:
        """Go on with the take that began (its first set was held back)."""
        self.take = None if self._held is None else self._held.take
        self.assembled.clear()


class PostureIntervalHolder(Protocol):
    """What the show loop sets the posture interval on, and resets for a new take."""

    posture_every: int

    def reset(self) -> None: ...


class ShowPipeline(Protocol):
    """What the show loop runs its frame sets through: `PlannedPipeline` on one machine,
    `app.cluster.live.ClusterRun` on a Ray cluster."""

    @property
    def pipeline(self) -> PostureIntervalHolder: ...

    def estimates(
        self, frame_sets: Iterator[FrameSet] | TakeFeed, ahead: int | Callable[[], int] | None = None
    ) -> Iterator[Estimate]: ...


class ShowRunner:
    """Runs one show on its own thread until stopped or its footage ends."""

    def __init__(
        self,
        show_id: int,
        spec: ShowSpec,
        body: Body,
        dictionary: PostureDictionary,
        cameras: CameraSet,
        store: Store,
        hub: LatestHub,
        on_frame: Callable[[ShowFrame], None] | None = None,
        flush_s: float = 0.2,
        dictionary_path: Path | None = None,
        extra_outputs: list[OutputTarget] | None = None,
        decoded_cache: Path | None = None,
        first_record: int = 0,
        first_take: int = 0,
        run: int = 0,
        cluster: str | None = None,
    ) -> None:
        """`decoded_cache`: where preloaded footage is kept decoded (app/console/sources.py).
        `first_record`, `first_take`: where this run goes on in the show's stored motion
        (Store.next_run), so that a show run again adds takes and overwrites nothing; `run`
        counts the show's runs from 0. `cluster`: the Ray cluster ("auto" or an address)
        whose camera workers and fitter estimate the frame sets (app/cluster/); None: this
        machine's scheduler."""
        self.cluster = cluster
        self._cluster_run: ClusterRun | None = None
        self.show_id = show_id
        self.first_record, self.first_take, self.run = first_record, first_take, run
        self.spec = spec
        self.body = body
        self.dictionary = dictionary
        self.cameras = cameras
        self.store = store
        self.hub = hub
        self.on_frame = on_frame
        self.flush_s = flush_s
        self.config = spec.estimator_config()
        self.outputs = list(dict.fromkeys([*spec.outputs, *(extra_outputs or [])]))
        self.sender: PoseSender | None = None
        self.dictionary_path = dictionary_path
        asked = None if spec.plan == "auto" else spec.plan
        self.plan = thread_plan(os.cpu_count() or 1, len(cameras.cameras), asked)
        self.lossless = isinstance(spec.source, RecordedSourceSpec) and spec.source.lossless
        period = 1.0 / cameras.cameras[0].fps
        self.rate = PostureRate(
            spec.posture_every,
            period,
            ceiling=spec.posture_every if self.lossless else max(spec.max_posture_every, spec.posture_every),
            overlapped=self.plan.pipelined,
        )
        # Live cameras on a cluster are opened by their workers, on the machines they are
        # wired to (app/cluster/capture.py); here only empty-stage clips are read.
        self.remote_capture = cluster is not None and isinstance(spec.source, LiveSourceSpec)
        self.sources: dict[str, FrameSource]
        if isinstance(spec.source, LiveSourceSpec) and self.remote_capture:
            self.sources, self.backgrounds = {}, background_clips(spec.source, cameras)
        else:
            self.sources, self.backgrounds = open_sources(spec.source, cameras, decoded_cache)
        self.state: str = "created"
        self.error: str | None = None
        # While starting: what it is doing and how far (0..100); then seconds from Start to
        # the first estimated frame set of the show itself.
        self.starting: dict[str, Any] | None = None
        self.first_frame_s: float | None = None
        self.health = HealthMonitor({c.name: c.fps for c in cameras.cameras})
        self._watcher = threading.Thread(target=self._watch, name=f"show-{show_id}-health", daemon=True)
        self.latest: ShowFrame | None = None
        self.frames = 0
        self.started_at: float | None = None
        # Room for the backlog the latency rule allows, and a frame more.
        self._queue_size = max(3, math.ceil(MAX_BACKLOG_S / period) + 2)
        self._threads: dict[str, CameraCapture] = {}
        self._assembler: FrameSetAssembler | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"show-{show_id}", daemon=True)
        self._done_ts: collections.deque[float] = collections.deque(maxlen=200)
        self._latency: collections.deque[float] = collections.deque(maxlen=2000)
        self._posture_ms: collections.deque[float] = collections.deque(maxlen=500)
        self._feed: TakeFeed | None = None  # while running: the frame sets being taken
        self.late_postures = 0  # fits that took effect after their own frame set
        # Camera health: timestamp skew against the others, and bumps against the background.
        self._skew: dict[str, collections.deque[float]] = {n: collections.deque(maxlen=200) for n in cameras.names}
        self.bumps: dict[str, BumpState] = {}
        self._bump_detectors: dict[str, BumpDetector] = {}
        if not self.remote_capture:  # else once the workers have the backgrounds
            self._watch_bumps()
        self._last_bump_check = 0.0
        # The last frame sets shown, for an overlay of a camera whose image is a preview
        # of an earlier one (live cameras captured on their workers' machines; elsewhere the
        # frame sets hold the images, which this would keep for nothing).
        self._recent: collections.deque[ShowFrame] = collections.deque(maxlen=256)

    # ----------------------------------------------------------------- control

    def start(self) -> None:
        self.state = "starting"
        self._step("opening", 0)
        self.started_at = time.time()
        self.hub.new_show(hello_message(self.body.skeleton, self.show_id, self.cameras.cameras[0].fps))
        self.store.update_show(self.show_id, state="running", started_at=self.started_at)
        self._thread.start()

    def stop(self, timeout_s: float = 120.0) -> None:
        """Ask the show to stop and wait until it has (at most `timeout_s`). The show sees
        the request between frame sets; one still building its pipeline, or compiling
        numba's kernels on its first frames with an empty cache (a fresh checkout, tens of
        seconds on a busy two-core machine), sees it only after that, and until then its
        camera set is still in use."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    # ----------------------------------------------------------------- status

    def _step(self, step: str, percent: float) -> None:
        self.starting = {"step": step, "percent": round(min(max(percent, 0.0), 100.0), 1)}
        log.info("show %d starting: %s (%.0f%%)", self.show_id, step, percent)

    def _watch_bumps(self) -> None:
        """A bump detector per camera, against its empty stage."""
        self._bump_detectors = {
            c.name: BumpDetector(self.backgrounds[c.name][0], c.K, BUMP_THRESHOLD_PX) for c in self.cameras.cameras
        }

    def _warm_up(self, run: ShowPipeline, begin: float) -> None:
        """Run the pipeline over the footage's first frame sets (a live camera's newest; the
        empty stage for live cameras captured on their workers) and forget them: numba's
        kernels compile (or load from their cache on disk), the body and the dictionary are
        touched, before the show says it runs. The sources are rewound."""
        period = 1.0 / self.cameras.cameras[0].fps
        sets = []
        for i in range(WARM_UP_FRAME_SETS):
            images: dict[str, np.ndarray | None]
            if self.remote_capture:
                images = {n: bg[i % len(bg)] for n, bg in self.backgrounds.items()}
            else:
                images = {n: src.read() for n, src in self.sources.items()}
            if any(img is None for img in images.values()):
                break
            sets.append(FrameSet(i, i * period, {n: img for n, img in images.items() if img is not None}))
        for src in self.sources.values():
            src.rewind()
        for k, _ in enumerate(run.estimates(iter(sets))):
            if self._stop.is_set():
                break
            self._step(f"warming up: frame set {k + 1} of {len(sets)}", begin + (100 - begin) * (k + 1) / len(sets))
        run.pipeline.reset()

    def _watch(self) -> None:
        """Once a second while the show runs: its figures into the health monitor."""
        while not self._stop.wait(HEALTH_PERIOD_S) and self.state == "running":
            try:
                self.health.sample(self.status(), time.time())
            except Exception:  # the watcher must never stop a show
                log.exception("health sample of show %d failed", self.show_id)

    def status(self) -> dict[str, Any]:
        ts = self._done_ts
        fps = (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 and ts[-1] > ts[0] else 0.0
        lat = np.array(self._latency) * 1000 if self._latency else np.zeros(0)
        send = np.array(self.hub.capture_to_send) * 1000 if self.hub.capture_to_send else np.zeros(0)
        est = self.latest.estimate if self.latest is not None else None
        cams = []
        for name, th in self._threads.items():
            tracked = est is not None and est.tracking.get(name) is not None
            if th.stats.error:
                state = "error"
            elif name in self.bumps and self.bumps[name].bumped:
                state = "bumped"
            elif th.stats.ended:
                state = "ended"
            elif th.stats.captured == 0:
                state = "waiting"
            elif self._cluster_run is not None and name in self._cluster_run.restarting:
                state = "restarting"  # its camera worker died: a spare takes the camera over
            else:
                state = "tracking" if tracked else "searching"
            cams.append(
                {
                    "name": name,
                    "state": state,
                    "fps": round(th.stats.fps(), 2),
                    "captured": th.stats.captured,
                    "dropped": th.stats.dropped,
                    "unmatched": self._assembler.unmatched[name] if self._assembler else 0,
                    "score": None if est is None else est.camera_scores.get(name),
                    "error": th.stats.error,
                    "late": th.stats.late,
                    "skew_ms": round(float(np.mean(np.abs(self._skew[name]))) * 1000, 3) if self._skew[name] else None,
                    "bumped": bool(self.bumps[name].bumped) if name in self.bumps else False,
                    "bump_px": round(self.bumps[name].displacement_px, 2) if name in self.bumps else None,
                }
            )

        def pct(a: np.ndarray, q: float) -> float | None:
            return round(float(np.percentile(a, q)), 2) if a.size else None

        return {
            "id": self.show_id,
            "state": self.state,
            "starting": self.starting,
            "first_frame_s": self.first_frame_s,
            "alarms": [a.to_dict() for a in self.health.alarms],
            "error": self.error,
            "frames": self.frames,
            "fps": round(fps, 2),
            "profile": {"name": self.spec.profile, "version": self.spec.profile_version},
            "posture_every": self.rate.every,
            "posture_every_target": self.spec.posture_every,
            "posture_rate_changes": self.rate.changes,
            "late_postures": self.late_postures,
            "plan": "cluster" if self.cluster is not None else self.plan.observe,
            "cluster": None if self._cluster_run is None else self._cluster_status(self._cluster_run),
            "skipped": self._assembler.skipped if self._assembler else 0,
            "outputs": [
                t.model_dump()
                | ({} if self.sender is None else {"sent": self.sender.stats.sent, "errors": self.sender.stats.errors})
                for t in self.outputs
            ],
            "latency_ms": {"p50": pct(lat, 50), "p99": pct(lat, 99)},
            "capture_to_send_ms": {"p50": pct(send, 50), "p99": pct(send, 99)},
            "posture_ms_p50": pct(np.array(self._posture_ms), 50) if self._posture_ms else None,
            "stream_clients": self.hub.clients,
            "position": None if est is None or est.position is None else np.round(est.position, 3).tolist(),
            "area": None if est is None else est.area,
            "cameras": cams,
        }

    def _cluster_status(self, run: ClusterRun) -> dict[str, Any]:
        return {
            "address": self.cluster,
            "restarting": sorted(run.restarting),
            "fitter_restarts": list(run.restarts),
            "camera_failovers": [[frame, camera] for frame, camera in run.cluster.failovers],
            "worker_pids": dict(run.cluster.pids),
            "lost_frame_sets": len(run.lost),
        }

    def _pipeline(self, index: Any) -> Any:
        """The context that runs the frame sets: this machine's scheduler, or the cluster."""
        if self.cluster is None:
            wait_ms = self.spec.posture_wait_ms
            wait = None  # every posture frame waits for its fit
            if not self.lossless and wait_ms is not None:
                wait = wait_until(lambda frame: self._posture_deadline(frame, wait_ms / 1e3))
            return planned_pipeline(
                self.body, self.dictionary, self.cameras, self.config, self.backgrounds, self.plan, index, wait
            )
        # On the cluster the fitter actor waits for every posture fit (`posture_wait_ms`
        # applies to this machine's scheduler only).
        from app.cluster.live import cluster_run
        from app.cluster.runner import CAMERA_WAIT_S

        return cluster_run(
            self.cluster,
            self.body,
            self.dictionary,
            self.cameras,
            self.config,
            self.backgrounds,
            index,
            self._worker_footage(),
            live=self.spec.source.devices if isinstance(self.spec.source, LiveSourceSpec) else None,
            queue_size=self._queue_size,
            # A lossless replay estimates every frame set whole: the fitter waits for each
            # camera's result until it comes or its worker is dead, however loaded the host.
            camera_wait_s=None if self.lossless else CAMERA_WAIT_S,
        )

    def _posture_deadline(self, frame: int, wait_s: float) -> float:
        """Until when (`time.time()`) a posture frame set waits for its fit: `wait_s` after
        its capture; with no end outside the feed (the warm-up)."""
        feed = self._feed
        got = None if feed is None else feed.assembled.get(frame)
        return math.inf if got is None else got.capture_ts + wait_s

    def _worker_footage(self) -> dict[str, Path] | None:
        """Recorded videos the cluster's camera workers read themselves (each the frames of
        its own camera, as a worker on the camera's machine would capture them), so that no
        image travels; None where the console must send the images: live cameras, image
        folders, a throttled drill (its frames are not the recording's own numbers)."""
        src = self.spec.source
        if not isinstance(src, RecordedSourceSpec) or src.throttle:
            return None
        paths = {n: Path(p) for n, p in src.paths.items()}
        if not all(p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES for p in paths.values()):
            return None
        return paths

    # ----------------------------------------------------------------- the loop

    def _run(self) -> None:
        pending: list[dict[str, Any]] = []
        ended = "failed"  # unless the loop ends as it should
        last_flush = time.time()
        names = self.body.skeleton.names
        writer = MotionWriter(self.store, self.show_id)
        frozen = False
        try:
            self._step("loading the footage", 0)
            for i, src in enumerate(self.sources.values()):
                if isinstance(src, PreloadedSource):
                    src.load()
                self._step("loading the footage", 30 * (i + 1) / len(self.sources))
            self._step("the dictionary's search index", 30)
            # What the fit derives from body and dictionary, kept beside the dictionary
            # (built once), before capture starts, so that a recording is not half over
            # when the first frame set is estimated.
            index = (
                cached_index(self.body, self.dictionary, self.config, self.dictionary_path)
                if self.dictionary_path is not None
                else None
            )
            recorded = isinstance(self.spec.source, RecordedSourceSpec)
            fps = self.cameras.cameras[0].fps
            if self.outputs:
                self.sender = PoseSender(self.outputs, self.body.skeleton, subject=f"vfs-show{self.show_id}")
            self._threads = {
                n: CaptureThread(
                    n,
                    s,
                    loop=recorded and self.spec.source.loop,  # type: ignore[union-attr]
                    start_ts=time.time() + 0.1,
                    queue_size=self._queue_size,
                    lossless=self.lossless,
                    deliver_fps=self.spec.source.throttle.get(n) if recorded else None,  # type: ignore[union-attr]
                )
                for n, s in self.sources.items()
            }
            self._step("threads and the observing process" if self.cluster is None else "the cluster's actors", 45)
            with self._pipeline(index) as run:
                if self.cluster is not None:
                    self._cluster_run = run
                if self.remote_capture:  # the live cameras are captured on their workers
                    self._threads = dict(run.captures)
                    self.backgrounds = {n: list(bg) for n, bg in run.backgrounds.items()}
                    self._watch_bumps()
                self._assembler = FrameSetAssembler(
                    self._threads,
                    tolerance_s=0.5 / fps,
                    max_backlog_s=None if self.lossless else MAX_BACKLOG_S,
                    recorded_fps=fps if recorded else None,
                )
                self._step("warming up", 55)
                self._warm_up(run, 55)
                freeze_long_lived()  # what the show set up stays: no full collection walks it
                frozen = True
                start_ts = time.time() + 0.05
                for th in self._threads.values():
                    th.start_ts = start_ts
                    th.start()
                self.state, self.starting = "running", None
                self._watcher.start()
                feed = TakeFeed(self._assembler, self._stop)
                self._feed = feed
                if self.remote_capture:  # each frame set names the frames its workers hold
                    run.capture_ids = lambda frame: feed.assembled[frame].captures
                announced: int | None = None
                while not feed.ended:
                    for est in run.estimates(feed, None if self.lossless else (lambda: self.rate.ahead)):
                        got = feed.assembled.pop(est.frame)
                        done = time.time()
                        if self.first_frame_s is None and self.started_at is not None:
                            self.first_frame_s = round(done - self.started_at, 3)
                        self._health(got, done)
                        self._done_ts.append(done)
                        self._latency.append(done - got.capture_ts)
                        t = est.timings_ms
                        observe_ms = t.get("foreground", 0.0) + t.get("tracking", 0.0)
                        if est.posture_estimated and "posture" in t:
                            # the fit's own time, not this thread's wait for it
                            self._posture_ms.append(t.get("posture_fit", t["posture"]))
                            if est.posture_frame is not None and est.posture_frame != est.frame:
                                self.late_postures += 1
                        if not self.lossless:
                            busy_s = (t.get("total", 0.0) - observe_ms) / 1e3
                            # Behind the cameras: from the capture to the start of its fit (the
                            # set may have been observed long before, while others were fitted).
                            behind_s = done - got.capture_ts - busy_s
                            # What the frame cost the cores: its fit ran on a thread of its own
                            # (beside the frames before, if it came late); this one waited for
                            # part of it.
                            cost_s = busy_s + (t["posture_fit"] - t["posture"]) / 1e3 if "posture_fit" in t else busy_s
                            every = self.rate.update(cost_s, est.posture_estimated, observe_ms / 1e3, behind_s)
                            run.pipeline.posture_every = every
                        take = self.first_take + got.take
                        if take != announced:
                            self.hub.take = take_message(self.show_id, take, self.run, got.capture_ts)
                            announced = take
                        body = frame_body(est, self.show_id, got.capture_ts, done) | {
                            "take": take,
                            "posture_every": run.pipeline.posture_every,
                        }
                        self.hub.publish(message_prefix(body), got.capture_ts)
                        if self.sender is not None:
                            self.sender.offer(est, got.capture_ts - start_ts)
                        record = estimate_record(est, names) | {
                            "seq": self.first_record + self.frames,
                            "capture_ts": round(got.capture_ts, 6),
                            "take": take,
                            "posture_every": run.pipeline.posture_every,
                        }
                        if self._cluster_run is not None and est.frame in self._cluster_run.restarts:
                            record["fitter_restarted"] = True  # a re-initialisation starts here
                        pending.append(record)
                        self.frames += 1
                        self.latest = ShowFrame(got.frame_set.images, est, record, got.capture_ts)
                        if self.remote_capture:  # its overlays pair previews with these
                            self._recent.append(self.latest)
                        if self.on_frame is not None:
                            self.on_frame(self.latest)
                        if done - last_flush >= self.flush_s:
                            writer.submit(pending)
                            pending, last_flush = [], done
                    feed.next_take()  # the footage looped: a new performance, both halves reset
                if feed.error is not None:
                    raise SourceError(feed.error)
            ended = "stopped"
        except Exception as exc:
            log.exception("show %d failed", self.show_id)
            ended, self.error = "failed", f"{type(exc).__name__}: {exc}"
        finally:
            if frozen:
                thaw_long_lived()
            if self.sender is not None:
                self.sender.close()
            for th in self._threads.values():
                th.stop()
            for th in self._threads.values():
                if th.ident is not None:  # a show that failed while warming up never started them
                    th.join(2.0)
            lost = writer.close()
            if lost is None:
                self.store.append_motion(self.show_id, pending)
            elif self.error is None:  # the last batch failed: the loop had no batch after it
                ended, self.error = "failed", f"{type(lost).__name__}: {lost}"
            # Only now, with every estimate stored, does the show say it has ended.
            self.state = ended
            final = self.status()
            stats = {k: v for k, v in final.items() if k not in ("cameras", "position")}
            stats["runs"] = self.run + 1  # the figures are the last run's
            stats["alarms"] = self.health.log
            stats["cameras"] = [
                {k: c[k] for k in ("name", "captured", "dropped", "unmatched")} for c in final["cameras"]
            ]
            self.store.update_show(
                self.show_id, state=self.state, stopped_at=time.time(), stats=stats, error=self.error
            )

    def _health(self, got: AssembledSet, now: float) -> None:
        mid = float(np.median(list(got.camera_ts.values())))
        for name, ts in got.camera_ts.items():
            self._skew[name].append(ts - mid)
        if now - self._last_bump_check >= BUMP_CHECK_S:
            self._last_bump_check = now
            for name, img in self._newest_images(got).items():
                self.bumps[name] = self._bump_detectors[name].update(img)

    def _newest_images(self, got: AssembledSet) -> dict[str, np.ndarray]:
        """Each camera's newest image here: the frame set's, or a live camera's newest
        preview from its worker."""
        images = dict(got.frame_set.images)
        for name, cap in self._threads.items():
            if name not in images and isinstance(cap, PreviewSource):
                preview = cap.newest_preview()
                if preview is not None:
                    images[name] = preview[1]
        return images

    # ----------------------------------------------------------------- overlays

    def overlay_jpeg(self, camera: str, quality: int = 80) -> bytes | None:
        """The newest image of `camera` with the estimated silhouette contour (white), the
        smoothed posture's (yellow) and the tracked target (red cross), as JPEG."""
        from app.overlay import silhouette

        latest = self.latest
        if latest is None:
            return None
        image = latest.images.get(camera)
        cap = self._threads.get(camera)
        if image is None and isinstance(cap, PreviewSource):
            # A live camera on its worker's machine: its newest preview, with the estimate
            # of the frame set it came from (a later one if that has gone by).
            preview = cap.newest_preview()
            if preview is not None:
                frame, image = preview
                latest = next((f for f in reversed(self._recent) if f.estimate.frame == frame), latest)
        if image is None:
            return None
        cam = self.cameras.camera(camera)
        img = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        for key, colour in (("smoothed", (0, 220, 255)), ("", (255, 255, 255))):
            mask = silhouette(self.body, latest.record, cam, key)
            if mask is not None:
                contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
                cv2.drawContours(img, contours, -1, colour, 2, cv2.LINE_AA)
        target = latest.estimate.tracking.get(camera)
        if target is not None:
            x, y = (round(float(v)) for v in target)
            cv2.drawMarker(img, (x, y), (0, 0, 255), cv2.MARKER_CROSS, 16, 2)
        score = latest.estimate.camera_scores.get(camera)
        label = f"{camera} frame {latest.estimate.frame}" + (f" score {score:.2f}" if score is not None else "")
        cv2.putText(img, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 255, 255), 1, cv2.LINE_AA)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
        return buf.tobytes() if ok else None
