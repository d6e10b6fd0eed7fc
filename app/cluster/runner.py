"""A show spread over machines with Ray: one camera worker per camera, one fitter, the
console's process as the clock that says which frame set is next.

Per frame set the driver (this process) asks every camera worker to observe frame k; each
worker reads the frame from its own footage (or takes the image the driver sends, for a
camera the console captures) and returns a `CameraResult` (up to about a kB) into Ray's
object store on its own node. The driver hands the fitter the references, not the
data, so the results go from the workers' nodes to the fitter's node directly, and gets the
estimate back. Calls to one actor from one caller run in the order they were made, so the
fitter fits the frame sets in order while the workers observe the next ones.

The per-frame data goes over Ray's actor calls, for their placement, ordering and error
reports (a dead worker's result is an error at once, which the faults below build on).
`make bench-cluster` measures what that costs against a ZeroMQ socket between the same two
actors, and the calls are the dearer: their CPU per frame set, not their latency, is what
limits the frame sets a second on a machine. Moving the cameras' results onto ZeroMQ
channels between the actors Ray placed is the next step (docs/cluster.md).

Faults:
- a camera worker that dies: the fitter fits the frame sets in flight without its result,
  so the area runs on the cameras left, and the camera moves at once to the spare worker
  kept warm on its node, which starts the camera's background model and tracker afresh;
  then a new spare starts there. Workers are not restarted by Ray: its restart of an actor
  takes seconds here, and calls made to the actor meanwhile wait for it;
- a fitter that dies: Ray restarts it from the same arguments; the frame sets in flight
  are lost, the next one starts with a re-initialisation (its pipeline is new), and
  `ClusterFrame.fitter_restarted` says where;
- a node that leaves: its workers and its spare go with it; new ones wait for a node with
  its cameras' resource, and the fit goes on with the cameras left.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import suppress
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import ray
from ray.exceptions import ActorDiedError, ActorUnavailableError, GetTimeoutError, RayError, RayTaskError

from app.cluster.actors import CameraWorker, Fitter
from app.cluster.payload import CameraResult
from estimator.body import Body
from estimator.camera import CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate
from estimator.posture.index import SearchIndex

log = logging.getLogger(__name__)

#: How long the fitter waits for a camera's result before it fits the frame set without it:
#: longer rides out a slow camera, shorter holds the show back less when one is gone.
CAMERA_WAIT_S = 0.25
#: How long it waits for a result from a camera worker that has died (a frame set sent to it
#: before its death was known), in case it finished that one first.
DEAD_WAIT_S = 0.02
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
    died: tuple[str, ...]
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

    def assign(self, *args: Any) -> int:
        """Take over a camera (`CameraWorker`'s arguments) from a worker that died: a new
        background model and tracker in this process, already warm."""
        self.worker = CameraWorker(*args)
        return self.worker.warm_up()

    def observe(self, frame: int, t: float, image: np.ndarray | None = None) -> CameraResult:
        return self.worker.observe(frame, t, image)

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
        #: camera name -> the newest of its workers (numbered from 0) that died.
        self.dead: dict[str, int] = {}

    def fit(
        self,
        frame: int,
        t: float,
        refs: Mapping[str, tuple[int, Any]],
        posture_every: int | None = None,
    ) -> FitResult:
        """The estimate of frame set `frame` from the cameras' results `refs` (camera name ->
        (the number of the worker it went to, the reference of its result))."""
        results: list[CameraResult] = []
        missing, died = [], []
        wait = self.camera_wait_s
        deadline = None if wait is None else time.monotonic() + wait
        for name, (worker, ref) in refs.items():
            try:
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                if worker <= self.dead.get(name, -1):
                    left = DEAD_WAIT_S if left is None else min(left, DEAD_WAIT_S)
                results.append(ray.get(ref, timeout=left))
            except (ActorDiedError, ActorUnavailableError):
                missing.append(name)
                died.append(name)
                self.dead[name] = max(worker, self.dead.get(name, -1))
            except GetTimeoutError:
                log.info("frame %d: camera %s was late: fitted without it", frame, name)
                missing.append(name)
        gathered = time.time()
        est = self.fitter.fit(frame, t, results, posture_every)
        return FitResult(
            est,
            tuple(missing),
            tuple(died),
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
class FrameRequest:
    """A frame set to estimate: frame number, t (seconds since the take began), capture_ts
    (`time.time()` when it is captured: not submitted before), and the cameras' images where
    the caller captured them (None: each worker reads its own footage)."""

    frame: int
    t: float
    capture_ts: float
    images: Mapping[str, np.ndarray] | None = None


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
        footage: camera name -> its recorded footage, which that camera's worker reads;
            None: the caller sends each frame set's images (`FrameRequest.images`).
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
        footage: Mapping[str, Path] | None = None,
        index: SearchIndex | None = None,
        camera_wait_s: float | None = CAMERA_WAIT_S,
        fitter_node: str | None = None,
    ) -> None:
        if not ray.is_initialized():
            raise RuntimeError("not connected to a Ray cluster: call app.cluster.runner.connect first")
        missing = [] if footage is None else [n for n in cameras.names if n not in footage]
        if missing:
            raise ValueError(f"no footage for cameras {missing}: give every camera's, or none and send the images")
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
        #: camera name -> the arguments its worker was made with (a spare takes them over).
        self._worker_args: dict[str, tuple[Any, ...]] = {}
        #: node resource (None: unpinned) -> how a worker is started there. A worker is not
        #: restarted by Ray (calls to an actor Ray restarts wait the seconds that takes);
        #: this object moves its camera to a spare and starts a new spare instead.
        self._worker_options: dict[str | None, Any] = {}
        self.workers: dict[str, Any] = {}
        #: camera name -> the number of its worker (0 first, one more at each take-over).
        self.worker_number = dict.fromkeys(cameras.names, 0)
        #: camera name -> the warm-up of a worker that took the camera over and may not be
        #: ready yet: it gets frame sets once that is done.
        self._warming: dict[str, Any] = {}
        #: node resource -> (a warm worker that takes over a camera whose worker died, its warm-up).
        self.spares: dict[str | None, tuple[Any, Any]] = {}
        for cam in cameras.cameras:
            args = (cam, cfg_ref, bg_refs[cam.name], None if footage is None else Path(footage[cam.name]))
            self._worker_args[cam.name] = args
            if cam.node not in self._worker_options:
                placement = {"resources": {cam.node: 0.001}} if cam.node else {"scheduling_strategy": "SPREAD"}
                self._worker_options[cam.node] = worker_cls.options(num_cpus=0, max_restarts=0, **placement)
                self._start_spare(cam.name)
            self.workers[cam.name] = self._worker_options[cam.node].remote(*args)
        fitter_placement = {"resources": {fitter_node: 0.001}} if fitter_node else {}
        self.fitter: Any = fitter_cls.options(
            num_cpus=0, max_restarts=-1, max_task_retries=0, **fitter_placement
        ).remote(body_ref, dict_ref, cameras, cfg_ref, backgrounds_ref, index_ref, camera_wait_s=camera_wait_s)
        warm = [w.warm_up.remote() for w in self.workers.values()] + [r for _, r in self.spares.values()]
        ray.get([*warm, self.fitter.pid.remote()], timeout=START_TIMEOUT_S)
        #: (frame, camera) where a camera moved to its spare.
        self.failovers: list[tuple[int, str]] = []
        self.restarting: set[str] = set()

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

    def submit(
        self, frame: int, t: float, images: Mapping[str, np.ndarray] | None = None, posture_every: int | None = None
    ) -> Any:
        """Start frame set `frame`: every worker observes it (its image from `images`, else
        from its own footage), the fitter fits it; returns the reference of its `FitResult`
        and the workers it went to (for `collect`)."""
        sent_to = self._ready(frame)
        number = self.worker_number
        if images is None:
            refs = {n: (number[n], w.observe.remote(frame, t)) for n, w in sent_to.items()}
        else:
            refs = {n: (number[n], w.observe.remote(frame, t, images[n])) for n, w in sent_to.items()}
        # The references go in a dict, so Ray hands them to the fitter unresolved: it
        # gets each one itself and fits without a camera whose worker is down.
        return self.fitter.fit.remote(frame, t, refs, posture_every), sent_to

    def collect(self, frame: int, t: float, capture_ts: float, submitted: tuple[Any, dict[str, Any]]) -> ClusterFrame:
        """The frame set started by `submit` (what it returned), once its estimate is back."""
        ref, sent_to = submitted
        try:
            res: FitResult = ray.get(ref)
        except RayTaskError as exc:  # the fit itself failed: a defect or bad input, not a fault
            raise exc.as_instanceof_cause() from None
        except RayError as exc:
            log.warning("frame %d: the fitter died (%s); it restarts", frame, type(exc).__name__)
            return ClusterFrame(frame, t, capture_ts, None, fitter_restarted=True)
        back = time.time()
        not_sent = tuple(n for n in self.cameras.names if n not in sent_to)
        self.restarting = set(res.died) | set(not_sent)
        for name in res.died:
            self._fail_over(name, frame, sent_to[name])
        done = res.worker_done_ts.values()
        slowest = max(done, default=res.gathered_ts)
        hops = {
            "capture->worker": (slowest - capture_ts) * 1e3,
            "worker->fitter": (res.gathered_ts - slowest) * 1e3,
            "fit": (res.done_ts - res.gathered_ts) * 1e3,
            "fitter->driver": (back - res.done_ts) * 1e3,
            "total": (back - capture_ts) * 1e3,
        }
        missing = res.missing + not_sent
        return ClusterFrame(frame, t, capture_ts, res.estimate, missing, False, hops, sum(res.payload_bytes.values()))

    def _start_spare(self, camera: str) -> None:
        """A new spare worker on `camera`'s node, warming up (made with that camera's
        arguments: it takes any camera of the node over with `assign`)."""
        node = self.cameras.camera(camera).node
        spare = self._worker_options[node].remote(*self._worker_args[camera])
        self.spares[node] = (spare, spare.warm_up.remote())

    def _fail_over(self, camera: str, frame: int, dead: Any) -> None:
        """Move `camera` from the worker `dead` to its node's spare (a new spare starts once
        it has taken over, so that the two do not share the cores meanwhile); once: the
        frame sets sent to the dead worker before this report its death too. While
        the spare is not ready (it was still warming up, or its node has left and it waits
        for one), the camera gets no frame sets and the fit goes on without it."""
        if self.workers[camera] is not dead:
            return
        node = self.cameras.camera(camera).node
        log.warning("frame %d: camera %s's worker died; a spare on its node takes over", frame, camera)
        if node in self.spares:
            spare, _ = self.spares.pop(node)
            warm = spare.assign.remote(*self._worker_args[camera])
        else:  # the node's spare is busy with another camera: a new worker, cold
            spare = self._worker_options[node].remote(*self._worker_args[camera])
            warm = spare.warm_up.remote()
        self.workers[camera] = spare
        self.worker_number[camera] += 1
        self._warming[camera] = warm
        self.failovers.append((frame, camera))

    def _ready(self, frame: int) -> dict[str, Any]:
        """The cameras' workers that take frame sets now (those that took a camera over once
        their warm-up is done)."""
        for camera, warm in list(self._warming.items()):
            done, _ = ray.wait([warm], timeout=0)
            if not done:
                continue
            del self._warming[camera]
            try:
                ray.get(warm)
            except RayError:  # it died too (its node left): another, which waits for a node
                self._fail_over(camera, frame, self.workers[camera])
            else:
                if self.cameras.camera(camera).node not in self.spares:
                    self._start_spare(camera)
        return {n: w for n, w in self.workers.items() if n not in self._warming}

    def estimates(
        self,
        frames: Iterable[FrameRequest],
        window: int | Callable[[], int] = 4,
        posture_every: Callable[[], int] | None = None,
    ) -> Iterator[ClusterFrame]:
        """Frame sets through the cluster, in order, at most `window` in flight (or as many
        as it says when asked before each submission). A frame set is submitted once
        `time.time()` reaches its capture_ts (a show's clock; a past one goes at once),
        with the posture interval `posture_every` says, and every estimate is taken as soon
        as it is back, also while waiting for the next capture. A frame set after one the
        fitter died with is marked `fitter_restarted`."""
        inflight: deque[tuple[int, float, float, Any]] = deque()
        after_loss = False

        def take() -> ClusterFrame:
            nonlocal after_loss
            got = self.collect(*inflight.popleft())
            if got.estimate is not None and after_loss:
                got = replace(got, fitter_restarted=True)
            after_loss = got.estimate is None
            return got

        def ready(timeout_s: float) -> bool:
            done, _ = ray.wait([inflight[0][3][0]], timeout=max(0.0, timeout_s))
            return bool(done)

        for req in frames:
            most = max(1, window() if callable(window) else window)
            while inflight and (len(inflight) >= most or ready(req.capture_ts - time.time())):
                yield take()
            wait_s = req.capture_ts - time.time()
            if wait_s > 0:
                time.sleep(wait_s)
            every = None if posture_every is None else posture_every()
            inflight.append((req.frame, req.t, req.capture_ts, self.submit(req.frame, req.t, req.images, every)))
        while inflight:
            yield take()

    def close(self) -> None:
        """Stop every actor (the Ray cluster stays, for a later show)."""
        for actor in [*self.workers.values(), *(s for s, _ in self.spares.values()), self.fitter]:
            with suppress(RayError):
                ray.kill(actor, no_restart=True)

    def __enter__(self) -> ClusterPipeline:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
