"""A show spread over machines with Ray: one camera worker per camera, one fitter, the
console's process (the driver) as the clock that says which frame set is next.

Ray places the actors (on the node the camera set names for a camera), starts, warms and
watches them. The frames go over ZeroMQ sockets between them (app/cluster/channels.py):
per frame set the driver tells the fitter which cameras' results to expect and tells each
camera worker to observe frame k: the image sent with it, else the frame of its live camera
that the set names (captured on the worker's machine, app/cluster/capture.py), else frame k
of its own footage. Each worker sends its `CameraResult` (up to about a kB)
straight to the fitter, and the fitter sends the estimate back. Every channel is ordered,
so the fitter fits the frame sets in order while the workers observe the next ones.

Each actor runs one long call, `serve`, for the show; Ray reports the death of an actor as
the failure of that call, which the driver checks between frame sets:
- a camera worker that dies: the driver tells the fitter, which fits the frame sets in
  flight without that camera, so the area runs on the cameras left; the camera moves at
  once to the spare worker kept warm on its node, which starts the camera's background
  model and tracker afresh; then a new spare starts there. Workers are not restarted by
  Ray: its restart of an actor takes seconds, and the spare is warm already;
- a fitter that dies: Ray restarts it from the same arguments; the frame sets in flight
  are lost, the next one starts with a re-initialisation (its pipeline is new), and
  `ClusterFrame.fitter_restarted` says where;
- a node that leaves: its workers and its spare go with it; new ones wait for a node with
  its cameras' resource, and the fit goes on with the cameras left.
"""

from __future__ import annotations

import logging
import socket
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import suppress
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import ray
from ray.exceptions import ActorUnavailableError, RayActorError, RayError, RayTaskError

from app.cluster.actors import CameraWorker, Fitter
from app.cluster.capture import PREVIEW_S, CaptureListener, RemoteCapture, preview_jpeg
from app.cluster.channels import Inbox, Outbox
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
#: How long the actors may take to start (imports, footage opened, numba's cached kernels).
START_TIMEOUT_S = 180.0
#: How often the driver looks for dead actors while it waits for an estimate.
WATCH_S = 0.02


def connect(address: str) -> dict[str, Any]:
    """Join a Ray cluster: "auto" starts a local one on this machine, anything else is the
    address of an existing one (`ray start --head` printed it). Returns what Ray says of its
    nodes. A second call in the same process keeps the first connection."""
    if not ray.is_initialized():
        if address != "auto":
            _reachable(address)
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


def _reachable(address: str, timeout_s: float = 3.0) -> None:
    """ConnectionError unless `address` (host:port of a Ray head) takes a TCP connection:
    Ray itself retries an address that does not answer for minutes."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise ConnectionError(
            f"--cluster {address!r}: give the head's HOST:PORT (`ray start --head` prints it) or auto"
        )
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConnectionError(
            f"no Ray cluster answers at {address} ({exc}): start it with `ray start --head --port {port}` on that "
            "machine, check the address and that the port is open (docs/cluster.md), or use --cluster auto"
        ) from None


def node_id() -> str:
    """The Ray node this process runs on."""
    return str(ray.get_runtime_context().get_node_id())


def node_host() -> str:
    """This node's address, where its actors bind their inboxes."""
    return str(ray.util.get_node_ip_address())


@dataclass(frozen=True)
class FitResult:
    """What the fitter sends back for a frame set: the estimate and what the hops cost."""

    frame: int
    estimate: Estimate
    missing: tuple[str, ...]
    died: tuple[str, ...]
    worker_done_ts: dict[str, float]
    gathered_ts: float
    done_ts: float
    payload_bytes: dict[str, int]


class CameraWorkerActor:
    """A camera worker as a Ray actor (`CameraWorker`'s arguments). Its inbox is bound when
    it starts; `serve` observes the frames sent there until told to stop."""

    def __init__(self, *args: Any) -> None:
        self.worker = CameraWorker(*args)
        self.inbox = Inbox(node_host())

    def address(self) -> str:
        return self.inbox.address

    def assign(self, *args: Any) -> int:
        """Take over a camera (`CameraWorker`'s arguments) from a worker that died: a new
        background model and tracker in this process, already warm."""
        self.worker.close()
        self.worker = CameraWorker(*args)
        return self.worker.warm_up()

    def warm_up(self) -> int:
        return self.worker.warm_up()

    def background(self) -> np.ndarray:
        """The camera's empty-stage frames the worker's model started from (a live camera's
        first frames, taken here)."""
        return self.worker.empty_stage

    def serve(self, fitter_address: str, number: int) -> None:
        """Observe every frame sent to the inbox and send the result to the fitter, as worker
        `number` of this camera (the fitter tells a dead worker's late results apart). A
        live camera's frame that is gone is reported as such, so the fit does not wait."""
        out = Outbox(fitter_address)
        previews: Outbox | None = None
        last_preview = 0.0
        name = self.worker.name
        try:
            while True:
                got = self.inbox.receive(None)
                if got is None:
                    continue
                msg = got[0]
                if msg[0] == "frame":
                    _, frame, t, image, take, capture = msg
                    result = self.worker.observe(frame, t, image, capture)
                    if result is None:
                        out.send(("nothing", name, number, take, frame))
                        continue
                    out.send(("result", name, number, take, result))
                    now = time.monotonic()
                    if previews is not None and capture is not None and now - last_preview >= PREVIEW_S:
                        previews.send(("preview", name, number, frame, preview_jpeg(self.worker.last_image)))
                        last_preview = now
                elif msg[0] == "capture" and self.worker.capture is not None:  # the show starts
                    self.worker.capture.start(msg[1], number)
                    previews = previews or Outbox(msg[1])
                elif msg[0] == "reset":
                    self.worker.reset()
                elif msg[0] == "fitter":  # the fitter restarted elsewhere
                    out.close()
                    out = Outbox(msg[1])
                elif msg[0] == "stop":
                    return
        finally:
            out.close()
            if previews is not None:
                previews.close()
            self.worker.close()

    def pid(self) -> int:
        return self.worker.pid()

    def node_id(self) -> str:
        return node_id()


@dataclass
class _Waiting:
    """A frame set the fitter has been told of, and the results of it that came."""

    frame: int
    t: float
    expected: dict[str, int]
    posture_every: int | None
    results: dict[str, tuple[CameraResult, int]] = field(default_factory=dict)
    since: float | None = None  # when it became the next to fit (monotonic seconds)
    absent: set[str] = field(default_factory=set)  # cameras whose worker had no frame for it


class FitterActor:
    """The fitter as a Ray actor (`Fitter`'s arguments): `serve` fits the frame sets it is
    told of, in order, from the results the workers send to its inbox."""

    def __init__(self, *args: Any, camera_wait_s: float | None = CAMERA_WAIT_S) -> None:
        self.fitter = Fitter(*args)
        self.camera_wait_s = camera_wait_s
        self.inbox = Inbox(node_host())

    def address(self) -> str:
        return self.inbox.address

    def serve(self, driver_address: str) -> None:
        out = Outbox(driver_address)
        waiting: deque[_Waiting] = deque()
        by_frame: dict[int, _Waiting] = {}
        # Results that came before the driver's word of their frame set (the two travel on
        # different sockets): frame -> camera -> (worker number, result, bytes).
        early: dict[int, dict[str, tuple[int, CameraResult | None, int]]] = {}
        dead: dict[str, int] = {}  # camera -> the newest of its workers that died
        fitted = -1  # the last frame fitted: results for it and before are late
        take = 0  # the performance (one more at each reset): a result of another is stale
        try:
            while True:
                got = self.inbox.receive(self._timeout(waiting))
                if got is not None:
                    msg, size = got
                    kind = msg[0]
                    if kind == "result":
                        _, camera, number, of_take, result = msg
                        if of_take != take:
                            continue
                        w = by_frame.get(result.frame)
                        if w is not None:
                            if w.expected.get(camera) == number:
                                w.results[camera] = (result, size)
                        elif result.frame > fitted:
                            early.setdefault(result.frame, {})[camera] = (number, result, size)
                    elif kind == "nothing":  # a live camera's frame that was gone
                        _, camera, number, of_take, frame = msg
                        if of_take != take:
                            continue
                        w = by_frame.get(frame)
                        if w is not None:
                            if w.expected.get(camera) == number:
                                w.absent.add(camera)
                        elif frame > fitted:
                            early.setdefault(frame, {})[camera] = (number, None, 0)
                    elif kind == "frame":
                        w = _Waiting(msg[1], msg[2], dict(msg[3]), msg[4])
                        for camera, (number, early_result, size) in early.pop(w.frame, {}).items():
                            if w.expected.get(camera) != number:
                                continue
                            if early_result is None:
                                w.absent.add(camera)
                            else:
                                w.results[camera] = (early_result, size)
                        waiting.append(w)
                        by_frame[w.frame] = w
                    elif kind == "dead":
                        dead[msg[1]] = max(msg[2], dead.get(msg[1], -1))
                    elif kind == "reset":
                        waiting.clear()
                        by_frame.clear()
                        early.clear()
                        fitted, take = -1, msg[1]
                        self.fitter.reset()
                    elif kind == "stop":
                        return
                while waiting and self._complete(waiting[0], dead):
                    w = waiting.popleft()
                    del by_frame[w.frame]
                    out.send(self._fit(w, dead))
                    fitted = w.frame
                    for f in [f for f in early if f <= fitted]:
                        del early[f]
        finally:
            out.close()

    def _timeout(self, waiting: deque[_Waiting]) -> float | None:
        """Seconds until the next frame set must be fitted with what came (None: no limit)."""
        if not waiting or self.camera_wait_s is None:
            return None  # every message wakes it: a result, or a camera's death
        head = waiting[0]
        if head.since is None:
            head.since = time.monotonic()
        return max(0.0, head.since + self.camera_wait_s - time.monotonic())

    def _complete(self, w: _Waiting, dead: dict[str, int]) -> bool:
        """Whether `w` can be fitted: every expected camera's result came, or its worker is
        dead, or the wait is over."""
        if w.since is None:
            w.since = time.monotonic()
        pending = [c for c, n in w.expected.items() if c not in w.results and c not in w.absent and n > dead.get(c, -1)]
        if not pending:
            return True
        return self.camera_wait_s is not None and time.monotonic() - w.since >= self.camera_wait_s

    def _fit(self, w: _Waiting, dead: dict[str, int]) -> FitResult:
        results = [r for r, _ in w.results.values()]
        missing = tuple(c for c in w.expected if c not in w.results)
        died = tuple(c for c in missing if w.expected[c] <= dead.get(c, -1))
        gathered = time.time()
        est = self.fitter.fit(w.frame, w.t, results, w.posture_every)
        return FitResult(
            w.frame,
            est,
            missing,
            died,
            {r.camera: r.done_ts for r in results},
            gathered,
            time.time(),
            {c: size for c, (_, size) in w.results.items()},
        )

    def pid(self) -> int:
        return self.fitter.pid()

    def node_id(self) -> str:
        return node_id()


@dataclass(frozen=True)
class FrameRequest:
    """A frame set to estimate: frame number, t (seconds since the take began), capture_ts
    (`time.time()` when it is captured: not submitted before), and the cameras' images where
    the caller captured them (None: each worker reads its own footage, or takes its live
    camera's frame that `captures` names)."""

    frame: int
    t: float
    capture_ts: float
    images: Mapping[str, np.ndarray] | None = None
    #: camera -> (worker number, index) of its frame, for cameras captured on their worker
    #: (`captures`); None: the images, or each worker's footage.
    captures: Mapping[str, tuple[int, int]] | None = None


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
        payload_bytes: the bytes of the cameras' result messages, summed.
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
        fitter_node: the Ray resource of the node the fitter runs on (None: any).
        live: camera name -> its device index or URL on the machine it is wired to: its
            worker captures it there (app/cluster/capture.py), `captures` has its
            `RemoteCapture` for the console, and `start_capture` starts it. A live camera
            missing from `backgrounds` takes its first frames, with the stage empty, as its
            background (`self.backgrounds` has every camera's).
        queue_size: the frames of a live camera the console keeps (its latency rule's room).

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
        live: Mapping[str, str] | None = None,
        queue_size: int = 64,
    ) -> None:
        if not ray.is_initialized():
            raise RuntimeError("not connected to a Ray cluster: call app.cluster.runner.connect first")
        missing = [] if footage is None else [n for n in cameras.names if n not in footage]
        if missing:
            raise ValueError(f"no footage for cameras {missing}: give every camera's, or none and send the images")
        live = dict(live or {})
        no_background = [n for n in cameras.names if n not in backgrounds and n not in live]
        if no_background:
            raise ValueError(f"no background for cameras {no_background}")
        self.cameras = cameras
        # Ray's handles are typed by the class they wrap; this module calls them only
        # through `.remote`, so they are held as Any. Two calls at a time: `serve` runs for
        # the show, and the small ones (address, pid, node) beside it.
        worker_cls: Any = ray.remote(CameraWorkerActor)
        fitter_cls: Any = ray.remote(FitterActor)
        cfg_ref = ray.put(config)
        bg_refs = {n: ray.put(np.asarray(backgrounds[n])) for n in cameras.names if n in backgrounds}
        #: node resource (None: unpinned) -> how a worker is started there.
        self._worker_options: dict[str | None, Any] = {}
        for cam in cameras.cameras:
            if cam.node not in self._worker_options:
                placement = {"resources": {cam.node: 0.001}} if cam.node else {"scheduling_strategy": "SPREAD"}
                self._worker_options[cam.node] = worker_cls.options(
                    num_cpus=0, max_restarts=0, max_concurrency=2, **placement
                )
        self.workers: dict[str, Any] = {}
        #: node resource -> (a warm worker that takes over a camera whose worker died, its warm-up).
        self.spares: dict[str | None, tuple[Any, Any]] = {}
        self.fitter: Any = None
        for cam in cameras.cameras:
            read = None if footage is None else Path(footage[cam.name])
            args = (cam, cfg_ref, bg_refs.get(cam.name), read, live.get(cam.name), queue_size)
            self.workers[cam.name] = self._worker_options[cam.node].remote(*args)
        # A live camera without an empty-stage clip: its worker took its first frames.
        taken = [n for n in cameras.names if n not in bg_refs]
        calls = {f"camera {n}'s worker": self.workers[n].background.remote() for n in taken}
        took = {n: np.asarray(got) for n, got in zip(taken, self._started(calls), strict=True)}
        bg_refs |= {n: ray.put(got) for n, got in took.items()}
        self.backgrounds = {n: np.asarray(backgrounds[n]) for n in cameras.names if n in backgrounds} | took
        if index is None:
            index = SearchIndex.build(body, dictionary, config)
        body_ref, dict_ref, index_ref = ray.put(body), ray.put(dictionary), ray.put(index)
        backgrounds_ref = ray.put(self.backgrounds)
        # Ray keeps an actor's constructor arguments for its restarts only while someone
        # holds their references: this object does, for as long as the show runs.
        self._held: list[Any] = [cfg_ref, *bg_refs.values(), body_ref, dict_ref, index_ref, backgrounds_ref]
        #: camera name -> the arguments a worker that takes the camera over is given.
        self._worker_args: dict[str, tuple[Any, ...]] = {
            cam.name: (
                cam,
                cfg_ref,
                bg_refs[cam.name],
                None if footage is None else Path(footage[cam.name]),
                live.get(cam.name),
                queue_size,
            )
            for cam in cameras.cameras
        }
        #: camera name -> the number of its worker (0 first, one more at each take-over).
        self.worker_number = dict.fromkeys(cameras.names, 0)
        for cam in cameras.cameras:
            if cam.node not in self.spares:
                self._start_spare(cam.name)
        fitter_placement = {"resources": {fitter_node: 0.001}} if fitter_node else {}
        self.fitter = fitter_cls.options(
            num_cpus=0, max_restarts=-1, max_task_retries=0, max_concurrency=2, **fitter_placement
        ).remote(body_ref, dict_ref, cameras, cfg_ref, backgrounds_ref, index_ref, camera_wait_s=camera_wait_s)
        warm = {f"camera {n}'s worker": w.warm_up.remote() for n, w in self.workers.items()}
        warm |= {f"the spare worker of node {node or '(any)'}": r for node, (_, r) in self.spares.items()}
        pids = self._started(warm | {"the fitter": self.fitter.pid.remote()})
        #: camera name -> its worker's process id, as of its start or take-over (the status
        #: shows it, so that a crew finds the process; the fault drills kill it).
        self.pids: dict[str, int] = dict(zip(self.workers, pids, strict=False))
        self.inbox = Inbox(node_host())  # the estimates
        #: camera name -> the console's side of a live camera captured on its worker.
        self.captures = {n: RemoteCapture(n, queue_size, self.start_capture) for n in live}
        self._listener = CaptureListener(node_host(), self.captures) if live else None
        self._capturing: set[str] = set()
        #: the long call of each actor: its failure is the actor's death.
        self._serving: dict[Any, tuple[str, str | None]] = {}
        self._start_fitter()
        #: camera name -> the channel to its worker.
        self._to_worker: dict[str, Outbox] = {}
        for name in cameras.names:
            self._serve_worker(name)
        #: camera name -> the take-over of a worker that may not be ready yet: it gets frame
        #: sets once that is done.
        self._warming: dict[str, Any] = {}
        #: (frame, camera) where a camera moved to its spare.
        self.failovers: list[tuple[int, str]] = []
        self.restarting: set[str] = set()
        self._arrived: dict[int, FitResult] = {}
        self._take = 0  # the performance, one more at each reset
        self._lost: set[int] = set()
        self._outstanding: set[int] = set()

    # ----------------------------------------------------------------- the actors

    def _start_fitter(self) -> None:
        """Open the channel to the fitter and start its `serve` (once, and after each of
        Ray's restarts of it)."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            try:
                address = ray.get(self.fitter.address.remote(), timeout=START_TIMEOUT_S)
                break
            except ActorUnavailableError:  # Ray is restarting it: ask again
                if time.monotonic() > deadline:
                    raise
                time.sleep(WATCH_S)
        self._to_fitter = Outbox(address)
        self._serving[self.fitter.serve.remote(self.inbox.address)] = ("fitter", None)

    def _serve_worker(self, camera: str) -> None:
        worker = self.workers[camera]
        old = self._to_worker.get(camera)
        if old is not None:
            old.close()
        self._to_worker[camera] = Outbox(ray.get(worker.address.remote(), timeout=START_TIMEOUT_S))
        ref = worker.serve.remote(self._to_fitter.address, self.worker_number[camera])
        self._serving[ref] = ("worker", camera)
        if camera in self._capturing and self._listener is not None:  # a take-over of a live camera
            self._to_worker[camera].send(("capture", self._listener.address))

    def _started(self, calls: Mapping[str, Any]) -> list[Any]:
        """What the actors' first calls (who -> its call) return, in order; an actor that
        could not start (a live camera that does not open on its machine) stops the show
        with who it was and why, and every actor started goes."""
        deadline = time.monotonic() + START_TIMEOUT_S
        got = []
        for who, ref in calls.items():
            try:
                got.append(ray.get(ref, timeout=max(1.0, deadline - time.monotonic())))
            except RayActorError as exc:
                started = [*self.workers.values(), *(s for s, _ in self.spares.values())]
                for actor in [*started, self.fitter]:
                    if actor is not None:
                        with suppress(RayError):
                            ray.kill(actor, no_restart=True)
                # Ray's message carries the actor's traceback; its last line is the reason.
                lines = [line for line in str(exc).splitlines() if line.strip()]
                reason = lines[-1].split(": ", 1)[-1] if lines else type(exc).__name__
                raise RuntimeError(f"{who} could not start: {reason}") from None
        return got

    def _start_spare(self, camera: str) -> None:
        """A new spare worker on `camera`'s node, warming up (made with that camera's
        arguments, but without its live camera, which one process at a time can hold: it
        takes any camera of the node over with `assign`, which opens that one's)."""
        node = self.cameras.camera(camera).node
        cam, cfg, bg, read, _, queue = self._worker_args[camera]
        spare = self._worker_options[node].remote(cam, cfg, bg, read, None, queue)
        self.spares[node] = (spare, spare.warm_up.remote())

    def start_capture(self, camera: str) -> None:
        """Start a live camera's capture on its worker (and on the workers that take it
        over later)."""
        if self._listener is None:
            raise ValueError(f"camera {camera} is not a live camera captured on its worker")
        self._capturing.add(camera)
        if camera not in self._warming:
            self._to_worker[camera].send(("capture", self._listener.address))

    def _fail_over(self, camera: str, frame: int) -> None:
        """Move `camera` to its node's spare (a new spare starts once it has taken over, so
        that the two do not share the cores meanwhile). While the spare is not ready (it was
        still warming up, or its node has left and it waits for one), the camera gets no
        frame sets and the fit goes on without it."""
        node = self.cameras.camera(camera).node
        log.warning("frame %d: camera %s's worker died; a spare on its node takes over", frame, camera)
        self._to_fitter.send(("dead", camera, self.worker_number[camera]))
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

    def _watch(self, frame: int) -> None:
        """Act on the actors that died since the last look, and on take-overs done."""
        done, _ = ray.wait(list(self._serving), num_returns=len(self._serving), timeout=0)
        for ref in done:
            kind, camera = self._serving.pop(ref)
            try:
                ray.get(ref)
                continue  # it stopped as it was told
            except RayTaskError as exc:  # a defect or bad input in the actor: the show fails with it
                raise exc.as_instanceof_cause() from None
            except RayError as exc:
                log.warning("frame %d: the %s died (%s)", frame, camera or kind, type(exc).__name__)
            if kind == "fitter":
                self._fitter_died()
            elif camera is not None:
                self._fail_over(camera, frame)
        for camera, warm in list(self._warming.items()):
            ready, _ = ray.wait([warm], timeout=0)
            if not ready:
                continue
            del self._warming[camera]
            try:
                self.pids[camera] = int(ray.get(warm))
            except RayError:  # it died too (its node left): another, which waits for a node
                self._fail_over(camera, frame)
                continue
            self._serve_worker(camera)
            if self.cameras.camera(camera).node not in self.spares:
                self._start_spare(camera)

    def _fitter_died(self) -> None:
        """The frame sets in flight are lost; wait for Ray's restart of the fitter and point
        the workers at it."""
        self._lost |= self._outstanding - set(self._arrived)
        self._to_fitter.close()
        self._start_fitter()
        for camera, out in self._to_worker.items():
            if camera not in self._warming:
                out.send(("fitter", self._to_fitter.address))

    # ----------------------------------------------------------------- frames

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
        """A new performance (a looping recording began again): every part starts afresh.
        Call it with no frame set in flight."""
        self._take += 1
        self._to_fitter.send(("reset", self._take))
        for out in self._to_worker.values():
            out.send(("reset",))

    def submit(
        self,
        frame: int,
        t: float,
        images: Mapping[str, np.ndarray] | None = None,
        posture_every: int | None = None,
        captures: Mapping[str, tuple[int, int]] | None = None,
    ) -> tuple[str, ...]:
        """Start frame set `frame`: the fitter is told which cameras to wait for, and each of
        those cameras' workers observes it (its image from `images`, else its live camera's
        frame `captures` names, else its own footage's). With `captures`, a camera it does not
        name is not in this frame set. Returns the cameras it went to."""
        self._watch(frame)
        sent = tuple(n for n in self.cameras.names if n not in self._warming and (captures is None or n in captures))
        self._to_fitter.send(("frame", frame, t, {n: self.worker_number[n] for n in sent}, posture_every))
        for n in sent:
            image = None if images is None else images[n]
            capture = None if captures is None else captures.get(n)
            self._to_worker[n].send(("frame", frame, t, image, self._take, capture))
        self._outstanding.add(frame)
        return sent

    def _take_arrivals(self, timeout_s: float) -> None:
        got = self.inbox.receive(timeout_s)
        while got is not None:
            res: FitResult = got[0]
            if res.frame in self._outstanding:
                self._arrived[res.frame] = res
            got = self.inbox.receive(0.0)

    def ready(self, frame: int, timeout_s: float) -> bool:
        """Whether frame set `frame`'s estimate is back (or lost), waiting at most `timeout_s`."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        looked = False
        while True:
            # What is here first: waiting on the inbox for an estimate already taken would
            # hold every frame set back by a poll's length when nothing else arrives.
            self._watch(frame)
            if frame in self._arrived or frame in self._lost:
                return True
            left = deadline - time.monotonic()
            if looked and left <= 0:
                return False
            self._take_arrivals(max(0.0, min(left, WATCH_S)))  # at least a look, however short the wait
            looked = True

    def collect(self, frame: int, t: float, capture_ts: float, sent: tuple[str, ...]) -> ClusterFrame:
        """The frame set started by `submit` (`sent`: what it returned), once its estimate is
        back, or None in its place where the fitter died with it."""
        while not self.ready(frame, 3600.0):
            pass
        self._outstanding.discard(frame)
        if frame in self._lost:
            self._lost.discard(frame)
            return ClusterFrame(frame, t, capture_ts, None, fitter_restarted=True)
        res = self._arrived.pop(frame)
        back = time.time()
        not_sent = tuple(n for n in self.cameras.names if n not in sent)
        self.restarting = set(res.died) | set(not_sent)
        slowest = max(res.worker_done_ts.values(), default=res.gathered_ts)
        hops = {
            "capture->worker": (slowest - capture_ts) * 1e3,
            "worker->fitter": (res.gathered_ts - slowest) * 1e3,
            "fit": (res.done_ts - res.gathered_ts) * 1e3,
            "fitter->driver": (back - res.done_ts) * 1e3,
            "total": (back - capture_ts) * 1e3,
        }
        missing = res.missing + not_sent
        return ClusterFrame(frame, t, capture_ts, res.estimate, missing, False, hops, sum(res.payload_bytes.values()))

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
        inflight: deque[tuple[int, float, float, tuple[str, ...]]] = deque()
        after_loss = False

        def take() -> ClusterFrame:
            nonlocal after_loss
            got = self.collect(*inflight.popleft())
            if got.estimate is not None and after_loss:
                got = replace(got, fitter_restarted=True)
            after_loss = got.estimate is None
            return got

        for req in frames:
            most = max(1, window() if callable(window) else window)
            while inflight and (len(inflight) >= most or self.ready(inflight[0][0], req.capture_ts - time.time())):
                yield take()
            wait_s = req.capture_ts - time.time()
            if wait_s > 0:
                time.sleep(wait_s)
            every = None if posture_every is None else posture_every()
            sent = self.submit(req.frame, req.t, req.images, every, req.captures)
            inflight.append((req.frame, req.t, req.capture_ts, sent))
        while inflight:
            yield take()

    def close(self) -> None:
        """Stop every actor (the Ray cluster stays, for a later show)."""
        for out in [*self._to_worker.values(), self._to_fitter]:
            out.send(("stop",))
            out.close()
        self.inbox.close()
        if self._listener is not None:
            self._listener.close()
        for actor in [*self.workers.values(), *(s for s, _ in self.spares.values()), self.fitter]:
            with suppress(RayError):
                ray.kill(actor, no_restart=True)

    def __enter__(self) -> ClusterPipeline:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
