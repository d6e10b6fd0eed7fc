"""A show spread over machines with Ray: one camera worker per camera, one fitter, the
console's process as the clock that says which frame set is next.

Per frame set the driver (this process) asks every camera worker to observe frame k; each
worker reads the frame from its own capture and returns a `CameraResult` (a few kB) into
Ray's object store on its own node. The driver hands the fitter the references, not the
data, so the results go from the workers' nodes to the fitter's node directly, and gets the
estimate back. Calls to one actor from one caller run in the order they were made, so the
fitter fits the frame sets in order while the workers observe the next ones.

Why Ray actor calls and not a ZeroMQ channel between the actors: `make bench-cluster`
measures what each hop adds. A hop costs about a millisecond on one machine, which the
frames' pipelining hides (the workers observe frame k+1 while frame k is fitted); it adds
latency, not lost frames, and it keeps Ray's restarts and placement for free.

Faults (Ray restarts a dead actor; its constructor runs again from the same arguments):
- a camera worker that dies: the fitter fits without its result (it waits at most
  `camera_wait_s` for it), so the area runs on the cameras left; the restarted worker
  starts its background model and tracker afresh and reads its footage on from the frame
  set it is asked for;
- a fitter that dies: the frame sets in flight are lost, the restarted one starts with a
  re-initialisation (its pipeline is new), and `ClusterFrame.fitter_restarted` says where;
- a node that leaves: Ray restarts its actors on another node where their resources allow,
  or keeps them restarting, and the fit goes on with the cameras left.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import ray
from ray.exceptions import GetTimeoutError, RayError, RayTaskError

from app.cluster.actors import CameraWorker, Fitter
from app.cluster.payload import CameraResult
from estimator.body import Body
from estimator.camera import CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate
from estimator.posture.index import SearchIndex

log = logging.getLogger(__name__)

#: How long the fitter waits for a camera's result before it fits the frame set without it.
CAMERA_WAIT_S = 1.0
#: How long the actors may take to start (imports, footage opened, numba's cached kernels).
START_TIMEOUT_S = 180.0


def connect(address: str) -> dict[str, Any]:
    """Join a Ray cluster: "auto" starts a local one on this machine, anything else is the
    address of an existing one (`ray start --head` printed it). Returns what Ray says of its
    nodes. A second call in the same process keeps the first connection."""
    if not ray.is_initialized():
        try:
            ray.init(
                address="local" if address == "auto" else address,
                include_dashboard=False,
                logging_level=logging.WARNING,
                log_to_driver=False,
            )
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise ConnectionError(
                f"cannot join the Ray cluster at {address!r}: {exc}. Start it with `ray start --head` on one "
                "machine and give the address it prints, or use --cluster auto for a local one"
            ) from exc
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    return {"nodes": len(nodes), "cpus": sum(n["Resources"].get("CPU", 0) for n in nodes)}


@dataclass(frozen=True)
class FitResult:
    """What the fitter returns for a frame set: the estimate and what the hops cost."""

    estimate: Estimate
    missing: tuple[str, ...]
    worker_done_ts: dict[str, float]
    gathered_ts: float
    done_ts: float
    payload_bytes: dict[str, int]


def node_id() -> str:
    """The Ray node this process runs on."""
    return str(ray.get_runtime_context().get_node_id())


class CameraWorkerActor:
    """A camera worker as a Ray actor (`CameraWorker`'s arguments)."""

    def __init__(self, *args: Any) -> None:
        self.worker = CameraWorker(*args)

    def observe(self, frame: int, t: float) -> CameraResult:
        return self.worker.observe(frame, t)

    def reset(self) -> None:
        self.worker.reset()

    def warm_up(self) -> int:
        return self.worker.warm_up()

    def pid(self) -> int:
        return self.worker.pid()

    def node_id(self) -> str:
        return node_id()


class FitterActor:
    """The fitter as a Ray actor: it gets the cameras' results itself (from the references
    the driver sends), so that they travel from the workers to it directly."""

    def __init__(self, *args: Any, camera_wait_s: float | None = CAMERA_WAIT_S) -> None:
        self.fitter = Fitter(*args)
        self.camera_wait_s = camera_wait_s

    def fit(self, frame: int, t: float, refs: Mapping[str, Any], posture_every: int | None = None) -> FitResult:
        results: list[CameraResult] = []
        missing = []
        wait = self.camera_wait_s
        deadline = None if wait is None else time.monotonic() + wait
        for name, ref in refs.items():
            try:
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                results.append(ray.get(ref, timeout=left))
            except (RayError, GetTimeoutError) as exc:
                log.info("frame %d: no result from camera %s (%s)", frame, name, type(exc).__name__)
                missing.append(name)
        gathered = time.time()
        est = self.fitter.fit(frame, t, results, posture_every)
        return FitResult(
            est,
            tuple(missing),
            {r.camera: r.done_ts for r in results},
            gathered,
            time.time(),
            {r.camera: r.payload_bytes for r in results},
        )

    def reset(self) -> None:
        self.fitter.reset()

    def pid(self) -> int:
        return self.fitter.pid()

    def node_id(self) -> str:
        return node_id()


@dataclass(frozen=True)
class ClusterFrame:
    """One frame set through the cluster.

    Attributes:
        frame, t: the frame set (t: seconds since the take began).
        capture_ts: seconds, `time.time()`, when the frame set was captured (released).
        estimate: its estimate, or None where the fitter died with it in flight.
        missing: cameras whose result did not reach the fit.
        fitter_restarted: the fitter died before this frame set: it starts here afresh.
        hops_ms: "capture->worker" (slowest camera, capture to its result), "worker->fitter"
            (the slowest camera's result to the fitter's having them all), "fit",
            "fitter->driver" and "total" (capture to the estimate back here), milliseconds.
        payload_bytes: the cameras' results, summed.
    """

    frame: int
    t: float
    capture_ts: float
    estimate: Estimate | None
    missing: tuple[str, ...] = ()
    fitter_restarted: bool = False
    hops_ms: dict[str, float] = field(default_factory=dict)
    payload_bytes: int = 0


class ClusterPipeline:
    """A camera worker per camera and a fitter, placed by Ray (arguments as `Pipeline`'s).

    Args:
        footage: camera name -> its recorded footage, which that camera's worker reads.
        camera_wait_s: how long the fitter waits for a camera's result (None: until it comes,
            or its worker dies: every camera in every fit, as `vfs estimate` does).

    A camera whose `node` is set gets its worker on the Ray node started with that
    resource (`ray start --resources '{"<node>": 1}'`); the others are spread over the nodes.
    """

    def __init__(
        self,
        body: Body,
        dictionary: PostureDictionary,
        cameras: CameraSet,
        config: EstimatorConfig,
        backgrounds: Mapping[str, np.ndarray | Sequence[np.ndarray]],
        footage: Mapping[str, Path],
        index: SearchIndex | None = None,
        camera_wait_s: float | None = CAMERA_WAIT_S,
        fitter_node: str | None = None,
    ) -> None:
        if not ray.is_initialized():
            raise RuntimeError("not connected to a Ray cluster: call app.cluster.runner.connect first")
        missing = [n for n in cameras.names if n not in footage]
        if missing:
            raise ValueError(f"no footage for cameras {missing}: a camera worker reads its own camera's frames")
        self.cameras = cameras
        # Ray's handles are typed by the class they wrap; this module calls them only
        # through `.remote`, so they are held as Any.
        worker_cls: Any = ray.remote(CameraWorkerActor)
        fitter_cls: Any = ray.remote(FitterActor)
        cfg_ref = ray.put(config)
        bg_refs = {n: ray.put(np.asarray(backgrounds[n])) for n in cameras.names}
        if index is None:
            index = SearchIndex.build(body, dictionary, config)
        body_ref, dict_ref, index_ref = ray.put(body), ray.put(dictionary), ray.put(index)
        backgrounds_ref = ray.put({n: np.asarray(backgrounds[n]) for n in cameras.names})
        # Ray keeps an actor's constructor arguments for its restarts only while someone
        # holds their references: this object does, for as long as the show runs.
        self._held: list[Any] = [cfg_ref, *bg_refs.values(), body_ref, dict_ref, index_ref, backgrounds_ref]
        self.workers: dict[str, Any] = {}
        for cam in cameras.cameras:
            placement: dict[str, Any] = (
                {"resources": {cam.node: 0.001}} if cam.node else {"scheduling_strategy": "SPREAD"}
            )
            self.workers[cam.name] = worker_cls.options(
                num_cpus=0, max_restarts=-1, max_task_retries=0, **placement
            ).remote(cam, cfg_ref, bg_refs[cam.name], Path(footage[cam.name]))
        fitter_placement = {"resources": {fitter_node: 0.001}} if fitter_node else {}
        self.fitter: Any = fitter_cls.options(
            num_cpus=0, max_restarts=-1, max_task_retries=0, **fitter_placement
        ).remote(body_ref, dict_ref, cameras, cfg_ref, backgrounds_ref, index_ref, camera_wait_s=camera_wait_s)
        ray.get(
            [w.warm_up.remote() for w in self.workers.values()] + [self.fitter.pid.remote()], timeout=START_TIMEOUT_S
        )
        self.restarting: set[str] = set()
        self.fitter_restarts = 0

    def placement(self) -> dict[str, list[str]]:
        """Actor ("fitter" or a camera's name) -> the resources its node was started with,
        other than Ray's own (CPU, memory, ...): where Ray placed it."""
        own = ("CPU", "GPU", "memory", "object_store_memory", "node:", "accelerator_type:")
        resources = {n["NodeID"]: sorted(k for k in n["Resources"] if not k.startswith(own)) for n in ray.nodes()}
        actors = {**self.workers, "fitter": self.fitter}
        ids = ray.get([a.node_id.remote() for a in actors.values()])
        return {name: resources.get(i, []) for name, i in zip(actors, ids, strict=True)}

    def worker_pids(self) -> dict[str, int]:
        """Camera name -> its worker's process id (for the fault drills)."""
        return dict(zip(self.workers, ray.get([w.pid.remote() for w in self.workers.values()]), strict=True))

    def fitter_pid(self) -> int:
        return int(ray.get(self.fitter.pid.remote()))

    def reset(self) -> None:
        """A new performance (a looping recording began again): every part starts afresh."""
        ray.get([w.reset.remote() for w in self.workers.values()] + [self.fitter.reset.remote()])

    def submit(self, frame: int, t: float, posture_every: int | None = None) -> Any:
        """Start frame set `frame`: every worker observes it, the fitter fits it; returns
        the reference of its `FitResult`."""
        refs = {n: w.observe.remote(frame, t) for n, w in self.workers.items()}
        # The references go in a dict, so Ray hands them to the fitter unresolved: it
        # gets each one itself and fits without a camera whose worker is down.
        return self.fitter.fit.remote(frame, t, refs, posture_every)

    def collect(self, frame: int, t: float, capture_ts: float, ref: Any) -> ClusterFrame:
        """The frame set started by `submit`, once its estimate is back."""
        try:
            res: FitResult = ray.get(ref)
        except RayTaskError as exc:  # the fit itself failed: a defect or bad input, not a fault
            raise exc.as_instanceof_cause() from None
        except RayError as exc:
            log.warning("frame %d: the fitter died (%s); it restarts", frame, type(exc).__name__)
            self.fitter_restarts += 1
            return ClusterFrame(frame, t, capture_ts, None, fitter_restarted=True)
        back = time.time()
        self.restarting = set(res.missing)
        done = res.worker_done_ts.values()
        slowest = max(done, default=res.gathered_ts)
        hops = {
            "capture->worker": (slowest - capture_ts) * 1e3,
            "worker->fitter": (res.gathered_ts - slowest) * 1e3,
            "fit": (res.done_ts - res.gathered_ts) * 1e3,
            "fitter->driver": (back - res.done_ts) * 1e3,
            "total": (back - capture_ts) * 1e3,
        }
        return ClusterFrame(
            frame, t, capture_ts, res.estimate, res.missing, False, hops, sum(res.payload_bytes.values())
        )

    def estimates(self, frames: Iterable[tuple[int, float, float]], window: int = 4) -> Iterator[ClusterFrame]:
        """Frame sets (frame, t seconds, capture_ts) through the cluster, in order, at most
        `window` in flight; a frame set after one the fitter died with is marked
        `fitter_restarted`."""
        inflight: deque[tuple[int, float, float, Any]] = deque()
        restarted = False
        for frame, t, capture_ts in frames:
            inflight.append((frame, t, capture_ts, self.submit(frame, t)))
            while len(inflight) >= window:
                got = self.collect(*inflight.popleft())
                if got.estimate is not None and restarted:
                    got = ClusterFrame(**{**got.__dict__, "fitter_restarted": True})
                restarted = got.estimate is None
                yield got
        while inflight:
            got = self.collect(*inflight.popleft())
            if got.estimate is not None and restarted:
                got = ClusterFrame(**{**got.__dict__, "fitter_restarted": True})
            restarted = got.estimate is None
            yield got

    def close(self) -> None:
        """Stop every actor (the Ray cluster stays, for a later show)."""
        for actor in [*self.workers.values(), self.fitter]:
            ray.kill(actor, no_restart=True)

    def __enter__(self) -> ClusterPipeline:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
