"""Where the two halves of every frame run, for `vfs estimate` and for a live show alike.

A frame's per-camera half (foreground, tracking: `Pipeline.observe`) and its fitting half
(position and posture: `Pipeline.fit`, then `Pipeline.finish`) can run one after the other
("inline"), overlapped in a second thread of this process ("thread": `pipelined`) or in a
second process over shared memory ("process": app/observing.py). `thread_plan` chooses for
the machine's cores; `planned_pipeline` builds the pipeline, the threads and the process
a plan needs and runs frame sets through them. Every plan gives the same estimates.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import cv2
import numba
import numpy as np

from app.observing import ObservingProcess, observed_elsewhere
from estimator.body import Body
from estimator.camera import CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate, FrameSet
from estimator.pipeline import FittedHere, Pipeline, PostureOutcome, StartPosture, WaitPosture, wait_for_fit
from estimator.posture.index import SearchIndex
from estimator.posture.scoring import PostureFit


class RunOnce:
    """A call that runs once, on whichever thread asks for it first (`run`); `result`
    runs it if nobody has, else waits for it."""

    def __init__(self, fn: Callable[[Any], Estimate], arg: Any) -> None:
        self._fn, self._arg = fn, arg
        self._lock = threading.Lock()
        self._claimed = False
        self._done = threading.Event()
        self._value: Estimate | None = None
        self._error: BaseException | None = None

    def run(self) -> None:
        with self._lock:
            if self._claimed:
                return
            self._claimed = True
        try:
            self._value = self._fn(self._arg)
        except BaseException as e:  # handed to the thread that asks for the result
            self._error = e
        finally:
            self._done.set()

    def result(self) -> Estimate:
        self.run()
        self._done.wait()
        if self._error is not None:
            raise self._error
        assert self._value is not None
        return self._value


def pipelined(pipe: Pipeline, frame_sets: Iterable[FrameSet], observer: ThreadPoolExecutor) -> Iterator[Estimate]:
    """The estimates of `frame_sets`, in order, the same as `pipe.update` of each.

    The calling thread fits (position, posture search) frame t while `observer` (one
    worker) observes frame t+1 (foreground, tracking); OpenCV and the compiled kernels
    release the GIL, so the two halves share the cores instead of taking turns. Frame
    t-1 is finished (smooth motion, joints) by whichever of the two is done with its half
    first, so that the shorter half takes it whichever that is (posture on every frame or
    not, a heavy frame or a light one). An estimate is yielded once the next frame is
    fitted (one frame of latency)."""
    it = iter(frame_sets)
    first = next(it, None)
    if first is None:
        return
    observed: Future[Any] = observer.submit(pipe.observe, first)
    finishing: RunOnce | None = None
    for fs in it:
        obs = observed.result()
        last = finishing

        def observe_then_finish(frame_set: FrameSet = fs, pending: RunOnce | None = last) -> Any:
            out = pipe.observe(frame_set)
            if pending is not None:
                pending.run()
            return out

        observed = observer.submit(observe_then_finish)
        fit = pipe.fit(obs)
        if last is not None:
            yield last.result()
        finishing = RunOnce(pipe.finish, fit)
    fit = pipe.fit(observed.result())
    if finishing is not None:
        yield finishing.result()
    yield pipe.finish(fit)


#: How the per-camera half of each frame runs beside the fitting half: "inline" (one
#: `update` after the other), "thread" (`pipelined`) or "process" (`app.observing`).
ObserveMode = Literal["inline", "thread", "process"]


@dataclass(frozen=True)
class ThreadPlan:
    """How a run uses the cores: threads for the cameras' foreground and
    tracking, numba threads of the fitting thread, and where the per-camera half of the
    frames after the one being fitted runs (`ObserveMode`)."""

    camera_threads: int
    numba_threads: int
    observe: ObserveMode

    @property
    def pipelined(self) -> bool:
        return self.observe != "inline"


def thread_plan(cpus: int, cameras: int, observe: ObserveMode | None = None) -> ThreadPlan:
    """The plan for a machine with `cpus` cores (`make bench` row d measures the plans of
    two cores against each other); `observe` forces where the per-camera half runs.

    With two cores or more, a second process observes the frame sets ahead while this one
    fits and finishes: in a thread of this process instead, the two halves' Python takes
    turns at the GIL, and on two cores row d puts the process ahead of the thread and of
    one frame after the other, with posture on every frame and on every 4th. On two cores
    each half gets one (the cameras one after the other, numba on one thread); with more,
    the cameras get threads of their own in the observing process and numba the cores
    left over (measured on two cores only). One core: one frame after the other."""
    cpus = max(cpus, 1)
    if observe is None:
        observe = "inline" if cpus == 1 else "process"
    if observe == "inline":
        return ThreadPlan(min(cameras, cpus), cpus, "inline")
    if cpus <= 2:
        return ThreadPlan(1, 1, observe)
    return ThreadPlan(min(cameras, cpus - 1), cpus - 1, observe)


@contextmanager
def numba_threads(n: int) -> Iterator[None]:
    """numba's parallel loops called from this thread use at most `n` threads inside the
    block (numba's setting is the calling thread's own)."""
    before = numba.get_num_threads()
    numba.set_num_threads(max(1, min(n, before)))
    try:
        yield
    finally:
        numba.set_num_threads(before)


@contextmanager
def opencv_pool_off() -> Iterator[None]:
    """OpenCV's own thread pool off inside the block (process-wide: OpenCV has one
    setting). Every plan splits the cameras over threads or processes of its own, and the
    OpenCV calls of one camera or one fit are small: its pool gained them no wall time,
    while its workers wait for work spinning, taking the CPU the other half needs."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


@dataclass
class PostureRate:
    """The posture interval a live show runs at: its target (the show's `posture_every`),
    raised to the next of `LEVELS` when the fit cannot keep up with the cameras, lowered
    again when there is room. The position (tracking) runs on every frame set at every
    level; only when even the highest level cannot keep up are frame sets skipped.

    Per frame the show reports how long its fitting half took (`busy_s`: fit and finish in
    this process), whether it was a posture frame, how long the per-camera half took
    (`observe_s`, in the other process where the plan has one) and how far behind the
    cameras the frame set is (`behind_s`). The rate predicts each level's cost per frame
    from running means of posture and carried frames.

    Args:
        target: the interval asked for (1: posture on every frame).
        period_s: seconds between frame sets (1 / fps).
        ceiling: the highest interval it may go to.
        overlapped: whether the two halves run beside each other (a second process or
            thread): a frame then costs the longer half, else their sum.
        headroom: a level is taken only when its predicted cost is at most this share of
            the period (so that a lower level is not taken and left again at once).
        behind_limit_s: a frame set this far behind the cameras (from its capture to the
            start of its fit) moves up a level at once. Below the show's latency rule (sets
            50 ms behind the newest are skipped), which otherwise holds a show that does
            not quite keep up at that rule's edge, never further behind, at a level it
            cannot hold.
        ahead_s: the cameras' half may observe the sets of this many seconds ahead of the
            fit (`ahead`); more lets it work on through a longer posture frame, and holds
            more sets to be fitted where the fit falls behind.
    """

    target: int
    period_s: float
    ceiling: int = 4
    overlapped: bool = True
    headroom: float = 0.8
    behind_limit_s: float = 0.03
    ahead_s: float = 0.03
    #: Frames between two changes of level, so that the means settle at the new one.
    settle_frames: int = 50
    every: int = field(init=False)
    changes: int = field(default=0, init=False)

    #: The levels, lowest first (every frame, every 2nd, every 4th: the paper's).
    LEVELS: ClassVar[tuple[int, ...]] = (1, 2, 4)

    def __post_init__(self) -> None:
        if self.target < 1 or self.period_s <= 0:
            raise ValueError(f"PostureRate needs target >= 1 and period_s > 0, got {self.target}, {self.period_s}")
        self.levels = tuple(sorted({self.target} | {n for n in self.LEVELS if self.target < n <= self.ceiling}))
        self.every = self.target
        self._posture_s: float | None = None
        self._carry_s: float | None = None
        self._observe_s: float | None = None
        self._since_change = 0

    @staticmethod
    def _mean(old: float | None, new: float, weight: float = 0.1) -> float:
        return new if old is None else old + weight * (new - old)

    @property
    def ahead(self) -> int:
        """Frame sets the cameras' half may observe ahead of the one being fitted: those
        that arrive in `ahead_s` (a long posture frame), at least one. A live feed hands
        each set over as it arrives (`app.observing.observed_as_they_arrive`), so the sets
        that come while a posture frame is fitted are observed meanwhile and fitted right
        after it; allowed only one, the cameras' half sat idle then and observed them one
        after the other afterwards, and with four cameras the show fell behind."""
        return max(1, round(self.ahead_s / self.period_s))

    def cost_s(self, every: int) -> float | None:
        """Predicted seconds per frame set at interval `every` (None until both kinds of
        frame were seen)."""
        if self._posture_s is None:
            return None
        carry = self._carry_s if self._carry_s is not None else 0.0
        fit = (self._posture_s + (every - 1) * carry) / every
        observe = self._observe_s or 0.0
        return max(fit, observe) if self.overlapped else fit + observe

    def update(self, busy_s: float, posture: bool, observe_s: float, behind_s: float) -> int:
        """Record one frame set; returns the interval for the next ones."""
        if posture:
            self._posture_s = self._mean(self._posture_s, busy_s)
        else:
            self._carry_s = self._mean(self._carry_s, busy_s)
        self._observe_s = self._mean(self._observe_s, observe_s)
        self._since_change += 1
        at = self.levels.index(self.every)
        now = self.cost_s(self.every)
        too_slow = behind_s > self.behind_limit_s or (now is not None and now > self.period_s)
        if (
            too_slow
            and at + 1 < len(self.levels)
            and (self._since_change >= self.settle_frames or behind_s > self.behind_limit_s)
        ):
            self._set(self.levels[at + 1])
        elif at > 0 and self._since_change >= self.settle_frames:
            lower = self.cost_s(self.levels[at - 1])
            if lower is not None and lower <= self.headroom * self.period_s and behind_s <= self.behind_limit_s / 2:
                self._set(self.levels[at - 1])
        return self.every

    def _set(self, every: int) -> None:
        self.every = every
        self.changes += 1
        self._since_change = 0


def compiled_runtime() -> dict[str, Any]:
    """What the compiled kernels run with, for a benchmark's host line: numba's version,
    the threading layer in use (once a parallel kernel has run) and its threads, the CPU
    LLVM compiles for and its vector features, the settings that change them
    (`NUMBA_*`, `OMP_*`), how many of the estimator's kernels came from numba's cache
    (hits) or were compiled in this process (misses), and OpenCV's version and pool size
    (`opencv_pool_off` sets it to one inside a planned run)."""
    import pkgutil

    import llvmlite.binding as ll
    import numba
    from numba.core import config

    numba_config: Any = config  # its settings are set at import time, unknown to the type checker

    layer: str
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet
        layer = f"not started (asked: {numba_config.THREADING_LAYER})"
    features = ll.get_host_cpu_features()
    vector = [f for f in ("sse4.2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl") if features.get(f)]
    hits = misses = 0
    import estimator

    for info in pkgutil.walk_packages(estimator.__path__, "estimator."):
        module = sys.modules.get(info.name)
        if module is None:
            continue
        for obj in vars(module).values():
            stats = getattr(obj, "stats", None)
            if stats is not None and hasattr(stats, "cache_hits"):
                hits += sum(stats.cache_hits.values())
                misses += sum(stats.cache_misses.values())
    env = {k: v for k, v in os.environ.items() if k.startswith(("NUMBA_", "OMP_", "KMP_", "MKL_"))}
    return {
        "numba": numba.__version__,
        "threading_layer": layer,
        "threads": numba.get_num_threads(),
        "cpu_name": numba_config.CPU_NAME or ll.get_host_cpu_name(),
        "cpu_features": numba_config.CPU_FEATURES or " ".join(vector),
        "kernels_from_cache": hits,
        "kernels_compiled": misses,
        "environment": env,
        "opencv": cv2.__version__,
        "opencv_threads": cv2.getNumThreads(),
    }


def describe_runtime(runtime: dict[str, Any]) -> str:
    """`compiled_runtime()` in one line."""
    r = runtime
    return (
        f"numba {r['numba']}, threading layer {r['threading_layer']}, {r['threads']} threads, LLVM CPU "
        f"{r['cpu_name']} ({r['cpu_features']}), kernels {r['kernels_from_cache']} from the cache and "
        f"{r['kernels_compiled']} compiled here, environment {r['environment'] or 'none'}; OpenCV {r['opencv']}, "
        f"its pool {r['opencv_threads']} threads here (1 in a planned run)"
    )


def passive_openmp_threads() -> None:
    """Let numba's OpenMP threads sleep between parallel loops (`OMP_WAIT_POLICY=PASSIVE`,
    unless the environment sets it): libgomp keeps them spinning by default, which on two
    cores steals the CPU from the cameras' OpenCV threads that run between the posture
    searches (`OMP_WAIT_POLICY=ACTIVE make bench` against `make bench`, row d). Call before
    the first parallel kernel runs; child processes inherit it."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


@contextmanager
def posture_worker(numba_thread_count: int) -> Iterator[StartPosture]:
    """A thread that runs the posture fits handed to it one after the other, with numba's
    parallel loops on `numba_thread_count` threads (numba's setting is per thread): the
    `StartPosture` of a live show's pipeline, whose posture frames wait for their fit only
    so long (`wait_until`), so that a long fit does not hold up the frame sets after it.
    Its compiled kernels release the GIL, so the fit and the position path share the
    cores."""
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="posture") as worker:

        def start(work: Callable[[], PostureFit]) -> Future[PostureFit]:
            def run() -> PostureFit:
                with numba_threads(numba_thread_count):
                    return work()

            return worker.submit(run)

        yield start


def wait_until(deadline_of: Callable[[int], float]) -> WaitPosture:
    """The `WaitPosture` that waits for a posture frame's fit until `deadline_of(frame)`
    (seconds, `time.time()`): a live show's, whose frame sets must go out in time."""

    def wait(outcome: PostureOutcome, frame: int) -> bool:
        deadline = deadline_of(frame)
        try:
            outcome.result(timeout=None if math.isinf(deadline) else max(0.0, deadline - time.time()))
        except TimeoutError:
            return False
        return True

    return wait


@dataclass
class PlannedPipeline:
    """A pipeline with the threads (and the observing process) of its plan:
    `estimates(frame_sets)` runs frame sets through it, in order, as the plan says."""

    pipeline: Pipeline
    plan: ThreadPlan
    observer: ThreadPoolExecutor
    observing: ObservingProcess | None

    def estimates(
        self, frame_sets: Iterable[FrameSet], ahead: int | Callable[[], int] | None = None
    ) -> Iterator[Estimate]:
        """The estimates of `frame_sets`, the same as `pipeline.update` of each (after a
        reset, where the plan has an observing process). `ahead`: at most this many frame
        sets observed ahead of the one being fitted, or a callable asked before each fit (a
        live show keeps it small, so that the frame set it takes next is the newest;
        default: as many as the process holds)."""
        if self.observing is not None:
            return observed_elsewhere(self.pipeline, frame_sets, self.observing, ahead)
        if self.plan.observe == "thread":
            return pipelined(self.pipeline, frame_sets, self.observer)
        return map(self.pipeline.update, frame_sets)


@contextmanager
def planned_pipeline(
    body: Body,
    dictionary: PostureDictionary,
    cameras: CameraSet,
    config: EstimatorConfig,
    backgrounds: Mapping[str, np.ndarray | Sequence[np.ndarray]],
    plan: ThreadPlan,
    index: SearchIndex | None = None,
    wait_posture: WaitPosture | None = None,
) -> Iterator[PlannedPipeline]:
    """The pipeline (arguments as `Pipeline`'s) with what `plan` needs: numba's threads set
    for this thread, a pool for the cameras, a thread or a second process that observes the
    frame sets ahead, OpenCV's own pool off (`opencv_pool_off`), and with `wait_posture` (a
    live show's: `wait_until`) a thread that fits the posture frames (`posture_worker`); all
    of it stopped and given back on leaving the block. Without `wait_posture` every posture
    frame waits for its fit, which runs on this thread."""
    with (
        numba_threads(plan.numba_threads),
        opencv_pool_off(),
        ThreadPoolExecutor(max_workers=plan.camera_threads, thread_name_prefix="camera") as pool,
        ThreadPoolExecutor(max_workers=1, thread_name_prefix="observe") as observer,
        ExitStack() as stack,
    ):
        in_thread = plan.observe != "process" and plan.camera_threads > 1
        start_posture: StartPosture = FittedHere
        if wait_posture is not None:
            start_posture = stack.enter_context(posture_worker(plan.numba_threads))
        pipe = Pipeline(
            body,
            dictionary,
            cameras,
            config,
            backgrounds,
            pool.map if in_thread else map,
            index,
            start_posture=start_posture,
            wait_posture=wait_for_fit if wait_posture is None else wait_posture,
        )
        observing = None
        if plan.observe == "process":
            observing = stack.enter_context(
                ObservingProcess(cameras, config, backgrounds, camera_threads=plan.camera_threads)
            )
        yield PlannedPipeline(pipe, plan, observer, observing)
