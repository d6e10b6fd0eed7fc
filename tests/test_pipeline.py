"""End to end on a short rendered clip: the performer walks into view, poses, walks on."""

from __future__ import annotations

import math
import os
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from app.console.settings import get_settings
from app.estimate import run_estimation
from app.observing import ObservingProcess, observed_elsewhere
from app.records import read_jsonl
from app.schedule import RunOnce, ThreadPlan, pipelined, thread_plan
from app.synth import render_scenario
from app.video import read_frames
from estimator.body import skin
from estimator.camera import CameraSet
from estimator.config import EstimatorConfig, load_config
from estimator.dictionary import build_dictionary
from estimator.evaluation import FAILURE_THRESHOLD_M
from estimator.frames import Estimate, FrameSet
from estimator.pipeline import Pipeline
from estimator.posture import fit as posture_fit
from estimator.posture.fit import PostureFitter, local_candidates, tree_search
from estimator.posture.render.raster import RasterRenderer
from estimator.posture.scoring import FrameScorer, PostureFit
from estimator.posture.search import exhaustive_search
from estimator.skeleton import DEFAULT_POSTURE_JOINTS, forward_kinematics, matrix_from_quat_wxyz
from estimator.synth.scenario import GaitConfig, ProceduralConfig, Scenario, StepConfig, motion_for
from tests.conftest import REPO, needs_gl
from tests.footage_cache import footage_key, kept_footage

STEPS = [
    StepConfig(walk_to=[1.5, 1.5]),
    StepConfig(pose="hand_on_hip", hold_s=0.8),
    StepConfig(walk_to=[1.5, 2.4]),
]


def _scenario(gait: GaitConfig, seed: int, duration: float | None, jitter: float = 0.0) -> Scenario:
    proc = ProceduralConfig(start=[1.5, -1.4], steps=STEPS, gait=gait, pose_jitter_deg=jitter, pose_seed=seed)
    return Scenario.model_validate(
        {
            "name": f"walk_in_{seed}",
            "seed": seed,
            "duration_s": duration,
            "background_s": 0.3,
            "motion": {"procedural": proc.model_dump()},
            "stage": {"pairs": [0]},
        }
    )


@pytest.fixture(scope="module")
def clip(body, tmp_path_factory):
    """The walk-in clip, rendered once per machine (tests/footage_cache.py), and a
    dictionary from two other performances."""
    scenario = _scenario(GaitConfig(), 11, 4.0)
    body_file = tmp_path_factory.mktemp("walk_in_body") / "body.npz"
    body.save(body_file)
    out = kept_footage(
        get_settings().cache_dir,
        "walk_in",
        footage_key(scenario.model_dump(mode="json"), body_file),
        lambda folder: render_scenario(scenario, Path("."), body, folder),
    )
    # The dictionary: two other performances (other gait, jittered poses), never these frames.
    motions = [
        motion_for(
            _scenario(GaitConfig(speed_mps=v, stride_s=s, arm_swing_deg=a), 100 + i, None, 3.0),
            body.skeleton,
            body.hb,
            Path("."),
        ).resample(60.0)
        for i, (v, s, a) in enumerate([(1.0, 1.1, 13.0), (1.2, 0.95, 19.0)])
    ]
    d = build_dictionary(body.skeleton, motions, DEFAULT_POSTURE_JOINTS, math.radians(7))
    return out, d


class ComparingFitter:
    """The default posture fit, which also runs the exhaustive search over the same local
    candidates on every posture frame after the first, for comparison."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.inner = PostureFitter(config)
        self.agree: list[bool] = []

    def reset(self) -> None:
        self.inner.reset()

    def estimate(self, scorer: FrameScorer, previous: PostureFit | None, now: float) -> PostureFit:
        if previous is not None:
            fsr = local_candidates(scorer, previous)
            tree = tree_search(fsr, scorer.config)
            self.agree.append(tree.best == exhaustive_search(len(fsr.candidates), fsr.score).best)
        return self.inner.estimate(scorer, previous, now)


def _pipeline(body, d, folder: Path, every: int, fitter: ComparingFitter | None = None) -> Pipeline:
    """A fresh pipeline on the clip's cameras and empty-stage frames, posture every `every`."""
    cams = CameraSet.load(folder / "cameras.json")
    bgs = {c.name: read_frames(folder / f"background_{c.name}.mkv", 30) for c in cams.cameras}
    return Pipeline(body, d, cams, EstimatorConfig(posture_every=every), bgs, fitter=fitter)


@dataclass(frozen=True)
class SerialRun:
    """The clip estimated one update after the other, the reference the other loops must give."""

    estimates: list
    agree: list[bool]  # per posture frame after the first: tree search == exhaustive search


@pytest.fixture(scope="module")
def serial_runs(body, clip) -> Callable[[int], SerialRun]:
    """The serial run at a posture interval, made once per interval in this module: several
    tests compare their loop against the same reference, and each run costs seconds."""
    folder, d = clip
    runs: dict[int, SerialRun] = {}

    def run(every: int) -> SerialRun:
        if every not in runs:
            fitter = ComparingFitter(EstimatorConfig(posture_every=every))
            pipe = _pipeline(body, d, folder, every, fitter)
            ests = [pipe.update(fs) for fs in _clip_frame_sets(folder, pipe.cameras)]
            runs[every] = SerialRun(ests, list(fitter.agree))
        return runs[every]

    return run


@needs_gl
def test_walk_in_initialisation_search_and_accuracy(body, clip, serial_runs) -> None:
    folder, _ = clip
    gt = read_jsonl(folder / "ground_truth.jsonl")
    serial = serial_runs(2)
    ests = serial.estimates

    # Entering: both cameras see more than the silhouette area that starts tracking.
    cams = CameraSet.load(folder / "cameras.json")
    raster = RasterRenderer(body.match.faces)
    R = matrix_from_quat_wxyz(np.array([[r["rotations"][n] for n in body.skeleton.names] for r in gt]))
    root = np.array([r["position"] for r in gt])
    verts = skin(body.match, body.skeleton, R, root)
    area = np.stack([raster.render(verts, c, 1.0, (0, 0, 640, 480)).sum(axis=(1, 2)) for c in cams.cameras])
    entered = int(np.argmax((area >= EstimatorConfig().tracking.min_silhouette_px).all(axis=0)))
    started = next(e.frame for e in ests if e.position is not None)
    assert entered > 5, "the clip must start with the performer out of view"
    assert started - entered <= 50, (entered, started)

    # The two-level search finds the exhaustive optimum over the same candidates.
    assert np.mean(serial.agree) >= 0.95, np.mean(serial.agree)

    # And the estimates are right: after the first second in view, joints within 15 cm.
    share = _failure_share(body, gt, ests, started + 100)
    assert share < 0.1, share
    # Smooth playback started and every frame carries both postures.
    late = ests[-1]
    assert late.smoothed_rotations is not None and late.rotations is not None and late.playhead is not None


@needs_gl
def test_the_blend_config_gives_postures_beyond_the_dictionary_whose_joints_are_theirs(body, clip) -> None:
    """With the best profile (configs/profiles/best.yaml)'s settings, estimates carry postures that are no
    prototype's (blends, recombined arms), each estimate's joints are the forward
    kinematics of its rotations, and the estimates stay right."""
    folder, d = clip
    gt = read_jsonl(folder / "ground_truth.jsonl")
    cams = CameraSet.load(folder / "cameras.json")
    bgs = {c.name: read_frames(folder / f"background_{c.name}.mkv", 30) for c in cams.cameras}
    config = load_config(REPO / "configs" / "profiles" / "best.yaml").model_copy(update={"posture_every": 4})
    pipe = Pipeline(body, d, cams, config, bgs)
    videos = {c.name: read_frames(folder / f"{c.name}.mkv") for c in cams.cameras}
    frames = range(len(videos["cam0"]))
    ests = [pipe.update(FrameSet(f, f / 100.0, {n: v[f] for n, v in videos.items()})) for f in frames]
    posed = [e for e in ests if e.posture_estimated and e.rotations is not None and e.joints is not None]
    beyond = 0
    for e in posed:
        assert e.rotations is not None and e.joints is not None and e.posture_index is not None
        _, joints = forward_kinematics(body.skeleton, matrix_from_quat_wxyz(e.rotations)[None], e.joints[None, 0])
        np.testing.assert_allclose(joints[0], e.joints, atol=1e-6)
        # Below the root (which carries the yaw) a prototype's own rotations, up to sign?
        own = d.rotations[e.posture_index, 1:]
        beyond += not np.allclose(np.abs((e.rotations[1:] * own).sum(axis=-1)), 1.0, atol=1e-9)
    assert beyond > len(posed) // 4, (beyond, len(posed))
    share = _failure_share(body, gt, ests, posed[0].frame + 100)
    assert share < 0.1, share


def _failure_share(body, gt: list, ests: list, after: int) -> float:
    """Share of the posture frames after frame `after` whose largest posture-joint error
    (world) exceeds the suite's failure threshold (0.15 m)."""
    names = list(body.skeleton.names)
    pj = [names.index(n) for n in DEFAULT_POSTURE_JOINTS]
    errs = [
        np.linalg.norm(
            e.joints[pj] - np.array([gt[e.frame]["joints"][n] for n in DEFAULT_POSTURE_JOINTS]), axis=1
        ).max()
        for e in ests
        if e.posture_estimated and e.frame > after and e.joints is not None
    ]
    return float(np.mean(np.array(errs) > FAILURE_THRESHOLD_M))


def test_first_free_runs_once_and_hands_on_errors() -> None:
    """The pipelined loop's finish step runs exactly once however many threads ask for it,
    and its error reaches the thread that asks for the result."""
    calls = []
    job = RunOnce(lambda x: calls.append(x) or x, 7)
    with ThreadPoolExecutor(max_workers=4) as pool:
        list(pool.map(lambda _: job.run(), range(16)))
    assert job.result() == 7 and calls == [7]

    def fail(_: object) -> None:
        raise RuntimeError("finish failed")

    broken = RunOnce(fail, None)
    broken.run()
    with pytest.raises(RuntimeError, match="finish failed"):
        broken.result()


@needs_gl
def test_pipelined_estimates_equal_one_update_after_the_other(body, clip, serial_runs) -> None:
    """Observing frame t+1 on another thread while frame t is fitted, and finishing frame
    t-1 (smooth motion, joints) on whichever is free first (how `vfs estimate` runs),
    changes no estimate."""
    folder, d = clip
    ests = serial_runs(1).estimates
    pipe = _pipeline(body, d, folder, every=1)
    sets = iter(_clip_frame_sets(folder, pipe.cameras))
    with ThreadPoolExecutor(max_workers=1) as observer:
        again = list(pipelined(pipe, sets, observer))
    assert sum(e.posture_estimated for e in ests) > 200
    _assert_same_estimates(ests, again)


def _assert_same_estimates(ests: list, again: list) -> None:
    assert len(again) == len(ests)
    for a, b in zip(ests, again, strict=True):
        assert (a.frame, a.posture_index, a.score, a.area) == (b.frame, b.posture_index, b.score, b.area)
        assert (a.position is None) == (b.position is None)
        if a.position is not None and b.position is not None:
            assert np.array_equal(a.position, b.position)
        assert a.playhead == b.playhead
        assert a.timings_ms.keys() == b.timings_ms.keys()
        for x, y in ((a.joints, b.joints), (a.smoothed_joints, b.smoothed_joints)):
            assert (x is None) == (y is None)
            if x is not None and y is not None:
                assert np.array_equal(x, y)


def _clip_frame_sets(folder: Path, cams: CameraSet) -> list[FrameSet]:
    videos = {c.name: read_frames(folder / f"{c.name}.mkv") for c in cams.cameras}
    return [FrameSet(f, f / 100.0, {n: v[f] for n, v in videos.items()}) for f in range(len(videos["cam0"]))]


@needs_gl
def test_observing_in_another_process_changes_no_estimate(body, clip, serial_runs) -> None:
    """The per-camera half in a child process (frames and masks through shared memory,
    the frames ahead observed while this one is fitted) gives the estimates of one update
    after the other, also when the same process is used for a second run (reset), with
    few slots (each reused every third frame) and with its default."""
    folder, d = clip
    ests = serial_runs(1).estimates
    pipe = _pipeline(body, d, folder, every=1)
    cams = pipe.cameras
    bgs = {c.name: read_frames(folder / f"background_{c.name}.mkv", 30) for c in cams.cameras}
    sets = _clip_frame_sets(folder, cams)
    with ObservingProcess(cams, pipe.config, bgs, slots=3) as observing:
        _assert_same_estimates(ests, list(observed_elsewhere(pipe, sets, observing)))
        _assert_same_estimates(ests, list(observed_elsewhere(pipe, sets, observing)))
    with ObservingProcess(cams, pipe.config, bgs) as observing:
        _assert_same_estimates(ests, list(observed_elsewhere(pipe, iter(sets), observing)))
        # A live feed, handed to the child by a thread of its own as the sets arrive: the
        # same estimates, and never more sets taken ahead of the estimates handed out than
        # the room allows (the one being fitted and `ahead` after it).
        for ahead in (1, 3):
            live, taken = _ArrivingLive(sets).run(pipe, observing, ahead=ahead)
            _assert_same_estimates(ests, live)
            assert [f for f, _ in taken] == list(range(len(sets)))
            assert all(f - ahead <= handed_out <= f for f, handed_out in taken), taken


class _ArrivingLive:
    """A live feed (`LiveFrameSets`) whose sets are all there at once: it records, as each
    frame set is taken, how many estimates had been handed out by then."""

    live = True

    def __init__(self, sets: list[FrameSet]) -> None:
        self.sets = sets
        self.estimated = 0
        self.taken: list[tuple[int, int]] = []

    def run(
        self, pipe: Pipeline, observing: ObservingProcess, ahead: int
    ) -> tuple[list[Estimate], list[tuple[int, int]]]:
        """The estimates of the feed through `observed_elsewhere`, and (frame, estimates
        handed out) as each set was taken."""
        live = []
        for est in observed_elsewhere(pipe, self, observing, ahead=ahead):
            live.append(est)
            self.estimated = len(live)
        return live, self.taken

    def __iter__(self):
        for fs in self.sets:
            self.taken.append((fs.frame, self.estimated))
            yield fs


def test_observing_process_reports_bad_frames_and_errors_of_the_child(tmp_path: Path) -> None:
    """A frame set of the wrong size is refused here with what was wrong; an error inside
    the child (a background of another size than the camera's frames, or empty-stage
    frames it cannot use) reaches this process as itself, naming the frame or the set-up;
    a child that dies is a clear error."""
    from estimator.camera import Camera

    K = np.array([[50.0, 0.0, 32.0], [0.0, 50.0, 24.0], [0.0, 0.0, 1.0]])
    cams = CameraSet((Camera("cam0", (64, 48), 100.0, K, np.zeros(5), np.eye(3), np.array([0.0, 0.0, 5.0])),))
    config = EstimatorConfig()
    grey = np.full((48, 64), 100, np.uint8)
    with ObservingProcess(cams, config, {"cam0": [grey]}, slots=2) as observing:
        with pytest.raises(ValueError, match=r"frame 3, camera cam0: image is 32x48, the camera file says 64x48"):
            observing.submit(FrameSet(3, 0.03, {"cam0": np.zeros((48, 32), np.uint8)}))
        with pytest.raises(ValueError, match="frame 4: no image from camera cam0"):
            observing.submit(FrameSet(4, 0.04, {}))
        observing.submit(FrameSet(5, 0.05, {"cam0": grey}))
        with pytest.raises(RuntimeError, match="at most 1 fit in its 2 slots"):
            observing.submit(FrameSet(6, 0.06, {"cam0": grey}))
        obs = observing.result()
        assert obs.frame_set.frame == 5 and not obs.masks["cam0"].any() and not obs.states["cam0"].active
    with ObservingProcess(cams, config, {"cam0": [np.zeros((40, 64), np.uint8)]}) as observing:
        observing.submit(FrameSet(7, 0.07, {"cam0": grey}))
        with pytest.raises(ValueError, match="differs from background shape") as err:
            observing.result()
        assert "in the observing process, frame 7" in "".join(getattr(err.value, "__notes__", []))
    with pytest.raises(ValueError, match=r"expected \(H, W\) or \(N, H, W\) grey images") as err:
        ObservingProcess(cams, config, {"cam0": np.zeros(5, np.uint8)})
    assert "in the observing process, setting up" in "".join(getattr(err.value, "__notes__", []))
    with ObservingProcess(cams, config, {"cam0": [grey]}) as observing:
        os.kill(observing.pid, signal.SIGKILL)
        while observing.alive:
            time.sleep(0.01)
        with pytest.raises(RuntimeError, match=r"observing process ended unexpectedly \(exit code -9\)"):
            observing.submit(FrameSet(8, 0.08, {"cam0": grey}))


@needs_gl
@pytest.mark.parametrize("every", [1, 4])
def test_run_estimation_gives_the_estimates_of_one_update_after_the_other(body, clip, serial_runs, every: int) -> None:
    """`vfs estimate`'s loop (videos decoded, threads as `thread_plan` says for this
    machine and interval) changes no estimate, and gives numba's thread count back."""
    import numba

    folder, d = clip
    ests = serial_runs(every).estimates
    cams = CameraSet.load(folder / "cameras.json")
    bgs = {c.name: read_frames(folder / f"background_{c.name}.mkv", 30) for c in cams.cameras}
    videos = {c.name: folder / f"{c.name}.mkv" for c in cams.cameras}
    threads = numba.get_num_threads()
    got: list = []
    result = run_estimation(body, d, cams, EstimatorConfig(posture_every=every), videos, bgs, got.append)
    assert numba.get_num_threads() == threads
    assert result["frames"] == len(got) == len(ests)
    assert sum(e.posture_estimated for e in got) > 200 // every
    for a, b in zip(ests, got, strict=True):
        assert (a.frame, a.posture_index, a.score, a.area) == (b.frame, b.posture_index, b.score, b.area)


def test_thread_plan_gives_each_half_of_a_frame_a_core_on_two_cores() -> None:
    """On two cores the observing process and the fitting thread get one core each (no
    camera pool, numba on one thread), at either interval; more cores go to the cameras
    and to numba; one core does one frame after the other."""
    assert thread_plan(2, 2) == ThreadPlan(1, 1, "process")
    assert thread_plan(1, 4) == ThreadPlan(1, 1, "inline")
    assert thread_plan(4, 6) == ThreadPlan(3, 3, "process")
    assert thread_plan(8, 2) == ThreadPlan(2, 7, "process")
    assert thread_plan(16, 4) == ThreadPlan(4, 15, "process")
    # Forced: `vfs estimate --observe`.
    assert thread_plan(2, 2, "thread") == ThreadPlan(1, 1, "thread")
    assert thread_plan(2, 2, "inline") == ThreadPlan(2, 2, "inline")
    assert thread_plan(2, 2).pipelined and not thread_plan(1, 2).pipelined


@needs_gl
@pytest.mark.parametrize("initial", [True, False])
def test_first_posture_frame_runs_the_whole_dictionary_pass_at_once(body, clip, initial: bool, monkeypatch) -> None:
    """With `global_pass.initial` the first posture frame scores the representatives and
    searches the best clusters' members; without it the members wait for the next one."""
    folder, d = clip
    cams = CameraSet.load(folder / "cameras.json")
    bgs = {c.name: read_frames(folder / f"background_{c.name}.mkv", 30) for c in cams.cameras}
    config = EstimatorConfig.model_validate({"posture_every": 4, "global_pass": {"initial": initial}})
    calls: list[str] = []
    representatives, members = posture_fit.best_representatives, posture_fit.search_clusters

    def watched_representatives(*args):  # type: ignore[no-untyped-def]
        calls.append("representatives")
        return representatives(*args)

    def watched_members(*args):  # type: ignore[no-untyped-def]
        calls.append("members")
        return members(*args)

    monkeypatch.setattr(posture_fit, "best_representatives", watched_representatives)
    monkeypatch.setattr(posture_fit, "search_clusters", watched_members)
    pipe = Pipeline(body, d, cams, config, bgs)
    videos = {c.name: read_frames(folder / f"{c.name}.mkv") for c in cams.cameras}
    for f in range(len(videos["cam0"])):
        if pipe.update(FrameSet(f, f / 100.0, {n: v[f] for n, v in videos.items()})).posture_estimated:
            break
    assert calls == (["representatives", "members"] if initial else ["representatives"])


def test_observing_process_says_when_the_shared_memory_is_too_small(tmp_path: Path) -> None:
    from app.observing import check_shared_memory

    check_shared_memory(1024, str(tmp_path))
    with pytest.raises(RuntimeError, match=r"needs .* MB of shared memory, .* free: give the container more"):
        check_shared_memory(1 << 60, str(tmp_path))


@needs_gl
def test_a_saved_search_index_gives_the_estimates_of_one_built_here(body, clip, serial_runs, tmp_path: Path) -> None:
    """The search index saved beside the dictionary and read back (`app.cache.cached_index`,
    as `vfs estimate` uses it) changes no estimate; one built from other settings or
    another dictionary is refused."""
    from app.cache import cached_index, index_path
    from estimator.posture.index import SearchIndex, index_fingerprint

    folder, d = clip
    ests = serial_runs(2).estimates
    config = EstimatorConfig(posture_every=2)
    dpath = tmp_path / "d.npz"
    d.save(dpath)
    built = cached_index(body, d, config, dpath)
    saved = index_path(dpath, index_fingerprint(body, d, config))
    assert saved.is_file() and built.fingerprint == index_fingerprint(body, d, config)
    loaded = cached_index(body, d, config, dpath)
    for name in ("proto_radius", "proto_y_range", "proto_heading", "cluster_reps", "cluster_labels"):
        assert np.array_equal(getattr(loaded, name), getattr(built, name)), name
    cams = CameraSet.load(folder / "cameras.json")
    bgs = {c.name: read_frames(folder / f"background_{c.name}.mkv", 30) for c in cams.cameras}
    pipe = Pipeline(body, d, cams, config, bgs, index=loaded)
    again = [pipe.update(fs) for fs in _clip_frame_sets(folder, cams)]
    _assert_same_estimates(ests, again)
    other = config.model_copy(update={"global_pass": config.global_pass.model_copy(update={"clusters": 12})})
    with pytest.raises(ValueError, match="built from another body, dictionary or settings"):
        SearchIndex.load(saved, body, d, other)


class _HeldFitter:
    """The default posture fit, held at its start until `release` is set: it stands in for
    a posture frame that takes longer than the frames after it."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.inner = PostureFitter(config)
        self.release = threading.Event()
        self.started = 0

    def reset(self) -> None:
        self.inner.reset()

    def estimate(self, scorer: FrameScorer, previous: PostureFit | None, now: float) -> PostureFit:
        self.started += 1
        assert self.release.wait(60), "the test never released the fit"
        return self.inner.estimate(scorer, previous, now)


@needs_gl
def test_a_fit_its_frame_does_not_wait_for_takes_effect_later_and_the_frames_between_go_out(
    body, clip, serial_runs
) -> None:
    """A posture frame that waits for its fit (the default) gives the estimates of one
    update after the other, also with the fit on a worker thread. One that does not wait
    (a live show past its `posture_wait_ms`) goes out with the posture before, and so do
    the frames after it while the fit runs (held here); the fit takes effect on the first
    frame it is done by, naming the frame it was fitted to, and at the latest on the next
    posture frame, which waits for it."""
    folder, d = clip
    ests = serial_runs(4).estimates
    config = EstimatorConfig(posture_every=4)
    cams = CameraSet.load(folder / "cameras.json")
    bgs = {c.name: read_frames(folder / f"background_{c.name}.mkv", 30) for c in cams.cameras}
    sets = _clip_frame_sets(folder, cams)
    with ThreadPoolExecutor(max_workers=1) as worker:
        pipe = Pipeline(body, d, cams, config, bgs, start_posture=worker.submit)
        _assert_same_estimates(ests, [pipe.update(fs) for fs in sets])
    assert all(e.posture_frame == e.frame for e in ests if e.posture_estimated)

    fitter = _HeldFitter(config)
    fitter.release.set()
    posture_frames: list[int] = []  # the frames asked to wait, in order
    wait = {"on": True}

    def wait_if_asked(outcome, frame: int) -> bool:  # type: ignore[no-untyped-def]
        if frame not in posture_frames:
            posture_frames.append(frame)
        return wait["on"] and outcome.result() is not None

    def step() -> Estimate:
        e = pipe.update(next(frames))
        assert e.position is not None
        return e

    frames = iter(sets)
    with ThreadPoolExecutor(max_workers=1) as worker:
        pipe = Pipeline(body, d, cams, config, bgs, fitter=fitter, start_posture=worker.submit,
                        wait_posture=wait_if_asked)  # fmt: skip
        while not posture_frames:  # the first posture frame waits for its fit
            e = pipe.update(next(frames))
        first = posture_frames[0]
        assert e.posture_estimated and e.posture_frame == e.frame == first
        # The second does not, and its fit is held: it and the frames after it go out with
        # the first fit's posture ...
        wait["on"] = False
        fitter.release.clear()
        later = [step() for _ in range(4)]
        assert [e.frame for e in later] == [first + k for k in (1, 2, 3, 4)] and posture_frames == [first, first + 4]
        for e in [*later, step(), step()]:
            assert not e.posture_estimated and e.posture_frame == first
        # ... until it is done: it takes effect on the next frame, not a posture frame.
        fitter.release.set()
        while not pipe.pending.outcome.done():  # type: ignore[union-attr]
            time.sleep(0.01)
        e = step()
        assert e.posture_estimated and e.posture_frame == first + 4 and "posture_fit" in e.timings_ms
        assert len(posture_frames) == 2 and pipe.pending is None
        # The third posture frame's fit, held, is not done by the fourth: that one is put
        # off, and starts on the frame the third takes effect on, from it.
        fitter.release.clear()
        e = step()
        assert posture_frames[-1] == e.frame == first + 8 and e.posture_frame == first + 4
        for _ in range(4):
            e = step()
            assert not e.posture_estimated and e.posture_frame == first + 4
        assert posture_frames[-1] == first + 12 and pipe.put_off
        fitter.release.set()
        while not pipe.pending.outcome.done():  # type: ignore[union-attr]
            time.sleep(0.01)
        wait["on"] = True
        e = step()  # the third takes effect; the fourth starts and is waited for
        assert e.frame == first + 13 and posture_frames[-1] == e.frame
        assert e.posture_estimated and e.posture_frame == e.frame and pipe.pending is None and not pipe.put_off
        # Waited for, a late fit takes effect on the posture frame, which then fits its own.
        wait["on"] = False
        fitter.release.clear()
        while posture_frames[-1] != first + 16:
            e = step()
        wait["on"] = True
        threading.Timer(0.2, fitter.release.set).start()
        while posture_frames[-1] != first + 20:
            e = step()
        assert e.posture_estimated and e.posture_frame == e.frame == first + 20
