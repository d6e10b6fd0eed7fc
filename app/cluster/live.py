"""A live show's estimator on a Ray cluster (`vfs serve --cluster`): what the show loop
(app/console/show.py) runs in place of `app.schedule.planned_pipeline`.

The console keeps the frame-set assembler, the latency rule, the camera health and the
overlays as on one machine. For recorded videos each camera worker reads its own camera's
frames (the console sends the frame numbers, and decodes the footage too, for its pacing
and overlays). A live camera is captured by its worker on the machine it is wired to
(app/cluster/capture.py): the console learns of each frame's capture time, assembles the
frame sets from those, and names each camera's frame in the set; previews come back for the
overlays. Image folders and throttle drills are read by the console, which sends the
images (app/cluster/channels.py). The workers observe, the fitter fits, the estimates come
back in order. The show loop sets the posture
interval on `run.pipeline` as it does on one machine, and each frame set is sent with the
interval in force.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from app.cluster.capture import RemoteCapture
from app.cluster.runner import CAMERA_WAIT_S, ClusterPipeline, FrameRequest, connect
from app.console.show_spec import LiveSourceSpec
from estimator.body import Body
from estimator.camera import CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate, FrameSet
from estimator.posture.index import SearchIndex

#: Frame sets in flight when the show does not say (its latency rule usually does).
DEFAULT_AHEAD = 3
#: How long a camera's probe on its machine may take (a stream that does not answer fails
#: sooner, app/console/sources.py OPEN_TIMEOUT_MS).
PROBE_TIMEOUT_S = 60.0


class PostureInterval:
    """Stands where the show loop finds `run.pipeline`: the posture interval it sets, and
    `reset` for a new performance."""

    def __init__(self, cluster: ClusterPipeline, posture_every: int) -> None:
        self.cluster = cluster
        self.posture_every = posture_every

    def reset(self) -> None:
        self.cluster.reset()


class ClusterRun:
    """The cluster as the show loop drives it: `estimates(frame_sets, ahead)` like
    `PlannedPipeline.estimates`. A frame set the fitter died with yields no estimate;
    `restarts` lists the frames where the fitter began again with a re-initialisation."""

    def __init__(self, cluster: ClusterPipeline, posture_every: int, reads_footage: bool = False) -> None:
        """`reads_footage`: the workers read their recorded footage (no image is sent)."""
        self.cluster = cluster
        self.reads_footage = reads_footage
        self.pipeline = PostureInterval(cluster, posture_every)
        self.restarts: list[int] = []
        self.lost: list[int] = []
        #: frame set -> each live camera's frame in it, (worker number, index): the show
        #: loop says, from its assembler (a frame set without images takes these).
        self.capture_ids: Callable[[int], Mapping[str, tuple[int, int]]] | None = None

    @property
    def captures(self) -> dict[str, RemoteCapture]:
        """The live cameras captured on their workers, as the console's assembler reads them."""
        return self.cluster.captures

    @property
    def backgrounds(self) -> dict[str, np.ndarray]:
        """Every camera's empty-stage frames ((N, H, W) uint8), live ones' taken on their workers."""
        return self.cluster.backgrounds

    @property
    def restarting(self) -> set[str]:
        """Cameras whose result did not reach the last fit (their workers restarting)."""
        return self.cluster.restarting

    def estimates(
        self, frame_sets: Iterable[FrameSet], ahead: int | Callable[[], int] | None = None
    ) -> Iterator[Estimate]:
        """The estimates of `frame_sets`, in order, after a reset (a new performance)."""
        self.cluster.reset()
        requests = (self._request(fs) for fs in frame_sets)
        if ahead is None:
            window: int | Callable[[], int] = DEFAULT_AHEAD + 1
        elif callable(ahead):
            window = lambda: ahead() + 1  # noqa: E731 (the frame being fitted, and those observed ahead)
        else:
            window = ahead + 1
        for got in self.cluster.estimates(requests, window, lambda: self.pipeline.posture_every):
            if got.fitter_restarted:
                self.restarts.append(got.frame)
            if got.estimate is None:
                self.lost.append(got.frame)
                continue
            yield got.estimate

    def _request(self, fs: FrameSet) -> FrameRequest:
        """A frame set with its images where they are to be sent (a live show's warm-up sends
        the empty stage), else with the live cameras' frames named, else bare (the workers
        read their footage)."""
        if fs.images and not self.reads_footage:
            return FrameRequest(fs.frame, fs.t, 0.0, fs.images)
        captures = None if self.capture_ids is None else self.capture_ids(fs.frame)
        return FrameRequest(fs.frame, fs.t, 0.0, None, captures)


@contextmanager
def cluster_run(
    address: str,
    body: Body,
    dictionary: PostureDictionary,
    cameras: CameraSet,
    config: EstimatorConfig,
    backgrounds: Mapping[str, np.ndarray | Sequence[np.ndarray]],
    index: SearchIndex | None = None,
    footage: Mapping[str, Path] | None = None,
    live: Mapping[str, str] | None = None,
    queue_size: int = 64,
    camera_wait_s: float | None = CAMERA_WAIT_S,
) -> Iterator[ClusterRun]:
    """The show's actors on the Ray cluster at `address` ("auto": a local one), stopped on
    leaving the block (the cluster itself stays for the next show). `footage`: camera name
    -> the recorded video its worker reads; `live`: camera name -> the device its worker
    captures (`ClusterRun.captures`; `queue_size` frames kept for the assembler); neither:
    the images are sent. `camera_wait_s`: how long the fitter waits for a camera's result
    (None: until it comes or its worker is dead)."""
    connect(address)
    with ClusterPipeline(
        body,
        dictionary,
        cameras,
        config,
        backgrounds,
        footage,
        index,
        live=live,
        queue_size=queue_size,
        camera_wait_s=camera_wait_s,
    ) as cluster:
        yield ClusterRun(cluster, config.posture_every, reads_footage=footage is not None)


def _where_wired(address: str, cameras: CameraSet) -> None:
    """Join the cluster; SourceError where it has several machines and a live camera does
    not say which one it is wired to (its device means nothing until it does)."""
    import ray

    from app.console.sources import SourceError

    connect(address)
    several = sum(1 for n in ray.nodes() if n.get("Alive")) > 1
    unplaced = [c.name for c in cameras.cameras if c.node is None]
    if several and unplaced:
        raise SourceError(
            f"live cameras {unplaced} do not say which machine they are wired to: give each its `node` in the "
            "camera set (docs/cluster.md)"
        )


def probe_where_wired(address: str, spec: LiveSourceSpec, cameras: CameraSet) -> dict[str, dict[str, Any]]:
    """`app.console.show.probe_sources` of a live show's cameras, each tried on the machine
    its camera is wired to (the node its worker opens it on), not on the console's. A live
    camera without a `node` on a cluster of several machines is a SourceError."""
    import ray

    from app.console.show import probe_camera

    _where_wired(address, cameras)
    task: Any = ray.remote(num_cpus=0)(probe_camera)
    names = sorted(set(spec.devices) | set(cameras.names))
    refs = {}
    for name in names:
        node = cameras.camera(name).node if name in cameras.names else None
        refs[name] = task.options(**({"resources": {node: 0.001}} if node else {})).remote(
            name, spec.devices, cameras, spec
        )
    return {name: ray.get(ref, timeout=PROBE_TIMEOUT_S) for name, ref in refs.items()}


def empty_stage_where_wired(address: str, spec: LiveSourceSpec, cameras: CameraSet) -> dict[str, list[np.ndarray]]:
    """Each live camera's first BACKGROUND_FRAMES frames (the empty stage), captured on the
    machine its camera is wired to and brought here, as `open_sources` takes them on one
    machine. SourceError names a camera that does not open or delivers nothing."""
    import ray

    from app.console.sources import BACKGROUND_FRAMES, LiveSource, SourceError, first_frames, size_mismatch

    def capture(name: str, device: str, fps: float, size_wh: tuple[int, int]) -> list[np.ndarray]:
        source = LiveSource(device, fps)
        try:
            frames = first_frames(source, BACKGROUND_FRAMES, f"live camera {name}")
        finally:
            source.close()
        wrong = size_mismatch(frames[0], size_wh)
        if wrong:
            raise SourceError(wrong)
        return frames

    if set(spec.devices) != set(cameras.names):
        raise SourceError(
            f"the source must name exactly the camera set's cameras {sorted(cameras.names)}; got {sorted(spec.devices)}"
        )
    _where_wired(address, cameras)
    task: Any = ray.remote(num_cpus=0)(capture)
    refs = {}
    for cam in cameras.cameras:
        where = {"resources": {cam.node: 0.001}} if cam.node else {}
        refs[cam.name] = task.options(**where).remote(cam.name, spec.devices[cam.name], cam.fps, cam.size_wh)
    got = {}
    for name, ref in refs.items():
        try:
            got[name] = ray.get(ref, timeout=PROBE_TIMEOUT_S)
        except ray.exceptions.RayTaskError as exc:
            raise SourceError(f"camera {name}: {exc.cause}") from None
    return got
