"""One frame set in, one estimate out: the whole method of the paper in one object.

`Pipeline.update(frame_set) = finish(fit(observe(frame_set)))`:

  observe  per camera: foreground silhouette (silhouette.py) and KLT tracking, started on a
           large enough silhouette (tracking.py, paper 4.3); `CameraObserver` (observer.py)
  fit      locate: the body centre G on the plane H from the area's camera pair
           (position.py, eq. 2); then on every `posture_every`-th frame the posture:
           a `FrameScorer` bound to G, the area and the masks (posture/scoring.py) and the
           `PostureFitter` (posture/fit.py: local search, whole-dictionary pass, heading,
           the steps beyond the dictionary in posture/beyond.py)
  finish   smooth motion: the recorded sequence re-timed to the estimates (smoothing.py,
           paper 6.1), and the joints

`observe` touches only per-camera state and `finish` only the playback, so an application
may observe the next frame set and finish the last one while the current one is fitted
(app/schedule.py). The silhouette fit also anchors the tracker: the best shift per camera
tells where the body centre really is in that image, which corrects the (biased) mean of
the tracked corners for the following frames.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from estimator.body import Body
from estimator.camera import Area, CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate, FrameFit, FrameSet, Observation
from estimator.heading import turn_root, yaw_matrices
from estimator.observer import CameraObserver
from estimator.position import AreaSelector, position_from_pixels, tracking_cameras
from estimator.posture.fit import PostureFitter
from estimator.posture.index import SearchIndex
from estimator.posture.scoring import FrameScorer, MatchingCameras, PostureFit
from estimator.skeleton import forward_kinematics, matrix_from_quat_wxyz
from estimator.smoothing import RetimedPlayback
from estimator.tracking import TrackState

log = logging.getLogger(__name__)


class PostureStep(Protocol):
    """What fits a posture frame: `PostureFitter`, or a study's wrapper around one."""

    def estimate(self, scorer: FrameScorer, previous: PostureFit | None, now: float) -> PostureFit: ...

    def reset(self) -> None: ...


class PostureOutcome(Protocol):
    """A posture fit under way or done (`concurrent.futures.Future` is one): `done()`
    without waiting; `result()` waits for it (at most `timeout` seconds, else
    `TimeoutError`) and returns it, or raises what the fit raised."""

    def done(self) -> bool: ...

    def result(self, timeout: float | None = None) -> PostureFit: ...


#: How the pipeline starts a posture frame's fit: it hands over the fit to run and gets
#: back its outcome. The default (`FittedHere`) runs it at once on the calling thread; a
#: live show passes a worker thread's (app/schedule.py, `posture_worker`).
StartPosture = Callable[[Callable[[], PostureFit]], PostureOutcome]

#: How long a posture frame waits for its fit: called with the outcome and the frame
#: number, it returns whether the fit is done. False: the frame goes out with the posture
#: before, and the fit takes effect on the first later frame it is done by; the next
#: posture frame waits for it so long too, and is put off until then if it is not done.
#: The default (`wait_for_fit`) always waits.
WaitPosture = Callable[[PostureOutcome, int], bool]


class FittedHere:
    """A fit run at once on the calling thread: the default `StartPosture`."""

    def __init__(self, work: Callable[[], PostureFit]) -> None:
        self._fit = work()

    def done(self) -> bool:
        return True

    def result(self, timeout: float | None = None) -> PostureFit:
        return self._fit


def wait_for_fit(outcome: PostureOutcome, frame: int) -> bool:
    """The default `WaitPosture`: every posture frame waits for its own fit."""
    outcome.result()
    return True


@dataclass(frozen=True)
class PendingPosture:
    """A posture frame's fit, from its start to the frame it takes effect on.

    Attributes:
        frame: the frame set it was fitted to.
        g: (3,) metres, world, G on that frame (the fit's shifts correct it there).
        area: the area it was fitted in.
        targets: camera name -> (2,) pixels, each tracked camera's target on its frame.
        restarts: camera name -> how often that camera's tracker had started by then; a
            camera started again since learns no offset from this fit.
        outcome: the fit, under way or done.
        fit_ms: the fit's own milliseconds, once it has run (written by the fit).
    """

    frame: int
    g: np.ndarray
    area: Area
    targets: dict[str, np.ndarray]
    restarts: dict[str, int]
    outcome: PostureOutcome
    fit_ms: list[float]


class Pipeline:
    """Stateful estimator: `update(frame_set) -> Estimate`, `reset()`.

    Args:
        body: the subject's body.
        dictionary: her posture dictionary (same rig as the body).
        cameras: calibrated cameras with areas.
        config: algorithm parameters.
        backgrounds: camera name -> (H, W) or (N, H, W) grey empty-stage images.
        map_cameras: how per-camera work (foreground, tracking) is mapped over the
            cameras: the builtin `map` (default), or an executor's `map` from the
            application, which owns the threads (OpenCV releases the GIL).
        index: the search index of body and dictionary (`SearchIndex.build` or `.load`);
            default: built here.
        fitter: the posture step (default: a `PostureFitter` of `config`).
        start_posture: where a posture frame's fit runs (`StartPosture`; default: at
            once, on the calling thread).
        wait_posture: how long a posture frame waits for its fit (`WaitPosture`;
            default: until it is done, so that each fit takes effect on its own frame,
            wherever it runs). A live show waits only until the frame set is some
            milliseconds old (app/console/show.py): the sets after a long posture frame
            then go out without waiting for it, with the posture before.
    """

    def __init__(
        self,
        body: Body,
        dictionary: PostureDictionary,
        cameras: CameraSet,
        config: EstimatorConfig,
        backgrounds: Mapping[str, np.ndarray | Sequence[np.ndarray]],
        map_cameras: Callable[..., Iterable[Any]] = map,
        index: SearchIndex | None = None,
        fitter: PostureStep | None = None,
        start_posture: StartPosture = FittedHere,
        wait_posture: WaitPosture = wait_for_fit,
    ) -> None:
        if tuple(dictionary.joint_names) != tuple(body.skeleton.names):
            raise ValueError("the dictionary was built for another rig than the body's; rebuild it with this body")
        # The per-camera half first: it checks the backgrounds before the costly set-up.
        self.observer = CameraObserver(cameras, config, backgrounds, map_cameras)
        self.body = body
        self.dictionary = dictionary
        self.cameras = cameras
        self.config = config
        #: The posture interval in force (`config.posture_every` at first); a live show
        #: raises it when the fit cannot keep up with the cameras (app/schedule.py).
        self.posture_every = config.posture_every
        self.index = SearchIndex.build(body, dictionary, config) if index is None else index
        if self.index.num_prototypes != dictionary.num_prototypes:
            raise ValueError(
                f"the search index holds {self.index.num_prototypes} prototypes, the dictionary "
                f"{dictionary.num_prototypes}: build the index from this dictionary"
            )
        self.matching = MatchingCameras.of(cameras, config.search.matching_scale)
        self.fitter: PostureStep = PostureFitter(config) if fitter is None else fitter
        self.start_posture = start_posture
        self.wait_posture = wait_posture
        self.playback = RetimedPlayback(
            dictionary.sequence_rotations, self.index.sequence_vectors, dictionary.frame_time, config.smoothing
        )
        self.areas = AreaSelector(cameras)
        self.reset()

    def reset(self) -> None:
        pending: PendingPosture | None = getattr(self, "pending", None)
        if pending is not None:
            pending.outcome.result()  # the fitter is its own again only once the fit has ended
        self.pending: PendingPosture | None = None  # a fit its frame did not wait for
        self.put_off = False  # a posture frame put off until `pending` takes effect
        self.observer.reset()
        self.areas.reset()
        self.playback.reset()
        self.fitter.reset()
        self.offsets = {n: np.zeros(2) for n in self.cameras.names}
        self.restarts = dict.fromkeys(self.cameras.names, 0)
        self.position: np.ndarray | None = None
        self.posture: PostureFit | None = None  # the last posture frame's fit
        self.posture_frame: int | None = None  # the frame it was fitted to
        self._since_init = 0
        self._last_t: float | None = None

    # ------------------------------------------------------------------ frame
    def update(self, fs: FrameSet) -> Estimate:
        """One frame set in, its estimate out: `finish(fit(observe(fs)))`."""
        return self.finish(self.fit(self.observe(fs)))

    def observe(self, fs: FrameSet) -> Observation:
        """Foreground and tracking of every camera (the per-camera half of a frame,
        `CameraObserver`).

        Touches only the background models and trackers, so the application may observe
        frame t+1 on another thread (or in another process) while `fit` works on frame t
        (app/schedule.py); observations must be fitted in the order they were made."""
        return self.observer.observe(fs)

    def frame_scorer(
        self,
        g: np.ndarray,
        area: Area,
        masks: dict[str, np.ndarray],
        matching_masks: dict[str, np.ndarray] | None = None,
    ) -> FrameScorer:
        """The scorer of candidate postures at G in `area` against `masks` (camera name ->
        (H, W) bool), and `matching_masks` when the observation made them."""
        return FrameScorer(
            self.index, self.dictionary, self.body.skeleton, self.matching, self.config, g, area, masks, matching_masks
        )

    def fit(self, obs: Observation) -> FrameFit:
        """Position and posture of an observed frame set (the estimating half of a frame)."""
        fs, states = obs.frame_set, obs.states
        timings = dict(obs.timings_ms)
        t2 = time.perf_counter()
        dt = 0.0 if self._last_t is None else max(0.0, fs.t - self._last_t)
        self._last_t = fs.t
        for n, offset in obs.started.items():
            self.offsets[n] = np.array(offset, dtype=np.float64)  # own copy: offsets move in place
            self.restarts[n] += 1
        g, area = self.locate(states, dt)
        t3 = time.perf_counter()
        timings["position"] = (t3 - t2) * 1e3
        tracking = {n: (self._target_px(n, s) if s.active else None) for n, s in states.items()}
        targets = {n: px for n, px in tracking.items() if px is not None}

        estimated = False
        if g is not None and area is not None:
            g, estimated = self._posture_step(obs, g, area, targets, timings)
            self._since_init += 1
            self.position = g
        t4 = time.perf_counter()
        timings["posture"] = (t4 - t3) * 1e3
        last = self.posture
        return FrameFit(
            frame=fs.frame,
            t=fs.t,
            position=None if self.position is None else self.position.copy(),
            posture_index=None if last is None else last.prototype,
            yaw=0.0 if last is None else last.yaw,
            rotations=None if last is None or last.rotations is None else last.rotations.copy(),
            posture_estimated=estimated,
            score=None if last is None else last.score,
            camera_scores={} if last is None else dict(last.camera_scores),
            area=None if area is None else area.name,
            tracking=tracking,
            timings_ms=timings,
            posture_frame=None if last is None else self.posture_frame,
        )

    def _posture_step(
        self, obs: Observation, g: np.ndarray, area: Area, targets: dict[str, np.ndarray], timings: dict[str, float]
    ) -> tuple[np.ndarray, bool]:
        """The posture part of `fit`: G (moved by a fit that takes effect on its own frame)
        and whether a fit took effect on this frame.

        A fit its frame did not wait for takes effect on the first frame it is done by. It
        then corrects the trackers' offsets as on its own frame, but not G: that frame's
        estimate has gone out already. The next posture frame waits for it as for its own
        fit, which starts from it; if it is still not done, that posture frame is put off
        until the frame it takes effect on."""
        frame = obs.frame_set.frame
        due = (
            (self.posture is None and self.pending is None)
            or self._since_init % self.posture_every == 0
            or self.put_off
        )
        taken = False
        pending = self.pending
        if pending is not None:
            if pending.outcome.done() or (due and self.wait_posture(pending.outcome, frame)):
                self._take(pending, timings)
                taken = True
            elif due:
                self.put_off = True
                return g, False
        if due:
            self.put_off = False
            pending = self._start(obs, g, area, targets)
            if self.wait_posture(pending.outcome, frame):
                g = self._take(pending, timings)
                taken = True
            else:
                self.pending = pending
        return g, taken

    def _take(self, pending: PendingPosture, timings: dict[str, float]) -> np.ndarray:
        """Let a fit take effect: the posture, and the offsets its shifts teach the
        trackers that have not started again since; returns G of its frame moved by them."""
        fit = pending.outcome.result()
        self.pending = None
        self.posture, self.posture_frame = fit, pending.frame
        timings["posture_fit"] = pending.fit_ms[0]
        g, steps = self._refine(pending.g, pending.area, pending.targets, fit.shifts_px)
        for n, step in steps.items():
            if self.restarts[n] == pending.restarts[n]:
                self.offsets[n] += step
        return g

    def _start(self, obs: Observation, g: np.ndarray, area: Area, targets: dict[str, np.ndarray]) -> PendingPosture:
        """Start the fit of a posture frame. A fit that runs elsewhere reads copies of the
        masks: it may outlive its frame, whose masks may live in a buffer the next frame
        sets are observed into."""
        masks, small = obs.masks, obs.matching_masks
        if self.start_posture is not FittedHere:
            masks = {n: np.array(m, copy=True) for n, m in masks.items()}
            small = None if small is None else {n: np.array(m, copy=True) for n, m in small.items()}
        g = g.copy()
        previous, now, fitter = self.posture, obs.frame_set.t, self.fitter
        fit_ms: list[float] = []

        def work() -> PostureFit:
            t0 = time.perf_counter()
            fit = fitter.estimate(self.frame_scorer(g, area, masks, small), previous, now)
            fit_ms.append((time.perf_counter() - t0) * 1e3)
            return fit

        return PendingPosture(
            frame=obs.frame_set.frame,
            g=g,
            area=area,
            targets=dict(targets),  # each frame's own arrays, never moved in place
            restarts=dict(self.restarts),
            outcome=self.start_posture(work),
            fit_ms=fit_ms,
        )

    def finish(self, fit: FrameFit) -> Estimate:
        """Smooth motion and the joints of a fitted frame set.

        Touches only the playback, so the application may finish frame t on another
        thread while frame t+1 is fitted (app/schedule.py); fits must be finished in the
        order they were made."""
        timings = dict(fit.timings_ms)
        t4 = time.perf_counter()
        m = fit.posture_index
        new_vector = self.dictionary.vectors[m] if fit.posture_estimated and m is not None else None
        smoothed_q, play = self.playback.update(fit.t, new_vector)
        t5 = time.perf_counter()
        timings["smoothing"] = (t5 - t4) * 1e3

        rotations = joints = smoothed_joints = None
        if m is not None and fit.position is not None:
            g = fit.position
            local = self.dictionary.rotations[m] if fit.rotations is None else fit.rotations
            rotations = turn_root(local, fit.yaw)
            root = np.array([g[0], self.dictionary.root_height[m], g[2]])
            if fit.rotations is None:
                joints_body = self.dictionary.joints_body[m]
            else:
                _, at_origin = forward_kinematics(
                    self.body.skeleton, matrix_from_quat_wxyz(local[None]), np.zeros((1, 3))
                )
                joints_body = at_origin[0]
            joints = joints_body @ yaw_matrices(fit.yaw).T + root
            seq_root = self.dictionary.sequence_root[min(int(play.playhead), len(self.dictionary.sequence_root) - 1)]
            sroot = np.array([[g[0], seq_root[1], g[2]]])
            smoothed_q = turn_root(smoothed_q, fit.yaw)
            _, sj = forward_kinematics(self.body.skeleton, matrix_from_quat_wxyz(smoothed_q)[None], sroot)
            smoothed_joints = sj[0]
        observed_and_fitted = sum(timings[k] for k in ("foreground", "tracking", "position", "posture"))
        timings["total"] = observed_and_fitted + (time.perf_counter() - t4) * 1e3
        return Estimate(
            frame=fit.frame,
            t=fit.t,
            position=fit.position,
            posture_index=m,
            posture_estimated=fit.posture_estimated,
            score=fit.score,
            camera_scores=fit.camera_scores,
            rotations=rotations,
            joints=joints,
            smoothed_rotations=smoothed_q if m is not None else None,
            smoothed_joints=smoothed_joints,
            playhead=play.playhead if play.playing else None,
            area=fit.area,
            tracking=fit.tracking,
            timings_ms=timings,
            posture_frame=fit.posture_frame,
        )

    # ------------------------------------------------------------------ position
    def _target_px(self, name: str, state: TrackState) -> np.ndarray:
        if state.position_px is None:
            raise ValueError(f"camera {name}: an active tracker without a position")
        return state.position_px + self.offsets[name]

    def locate(self, states: dict[str, TrackState], dt: float) -> tuple[np.ndarray | None, Area | None]:
        """G (3,) metres, world, and the area she is in, from the tracked cameras' targets
        (dt: seconds since the last frame, for the hand-over between areas); (None, None)
        while no area has two tracked cameras."""
        usable = {n for n, s in states.items() if s.active}
        previous_area = self.areas.current
        area = self.areas.choose(self.position, usable)
        if area is None:
            return None, None
        hb = self.body.hb
        names = tracking_cameras(area, usable)
        try:
            g = position_from_pixels(self.cameras, names, np.array([self._target_px(n, states[n]) for n in names]), hb)
        except ValueError as exc:
            log.debug("no position: %s", exc)
            return None, None
        g_old = None
        old_names = [] if previous_area is None else tracking_cameras(previous_area, usable)
        if previous_area is not area and len(old_names) >= 2:
            try:
                g_old = position_from_pixels(
                    self.cameras, old_names, np.array([self._target_px(n, states[n]) for n in old_names]), hb
                )
            except ValueError:
                g_old = None
        return self.areas.smooth(area, g, g_old, dt), area

    def _refine(
        self, g: np.ndarray, area: Area, targets: dict[str, np.ndarray], shifts: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """G moved by the silhouette fit's best shifts, and per tracked camera (`targets`:
        its target pixel) the step of the offset between its corner mean and the body
        centre that it learns from them."""
        names = [n for n in area.cameras if n in shifts]
        if len(names) < 2:
            return g, {}
        hb = self.body.hb
        corrected = np.array([self.cameras.camera(n).project(g[None])[0] + shifts[n] for n in names])
        try:
            g_new = position_from_pixels(self.cameras, names, corrected, hb)
        except ValueError:
            return g, {}
        gain = self.config.tracking.offset_gain
        steps = {n: gain * (px - targets[n]) for n, px in zip(names, corrected, strict=True) if n in targets}
        return g_new, steps
