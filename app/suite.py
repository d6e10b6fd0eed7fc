"""`vfs evaluate-suite`: render the benchmark suite (cached), build the dictionaries from other
performances (cached), estimate every sequence and print Table 1.

Three protocols (configs/suite.yaml; `PROTOCOLS`, the default first):
* `held-out` (when the shared rehearsal takes exist): sequences are chains of show takes,
  a subject's dictionary is built from the rehearsal takes of the contents performed; no
  take in both (app/held_out.py). What a show meets.
* `varied-copies` (when the shared motion-capture folder exists): chains of time ranges of
  real BVH recordings; the dictionary of each tested sequence is every shared recording with
  that sequence's frames cut out, plus varied copies of the sequence itself. Kept to compare
  with the earlier figures: every tested frame has a dictionary posture a few degrees away.
* `procedural`: the built-in choreography; a subject's dictionary comes from other
  procedural performances of every scenario (other gaits, pose amplitudes, jitter, seeds).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import math
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from app.held_out import HeldOutSuiteConfig, held_out_performance, rehearsal_files
from estimator.config import EstimatorConfig
from estimator.fileformat import describe_validation_error
from estimator.retarget import Motion
from estimator.skeleton import Skeleton
from estimator.synth.scenario import (
    BodyConfig,
    BvhMotionConfig,
    BvhSegment,
    GaitConfig,
    MotionConfig,
    ProceduralConfig,
    RealismConfig,
    Scenario,
    StageConfig,
    StepConfig,
)

if TYPE_CHECKING:
    from app.body_fit import BodyFit
    from estimator.body import Body

log = logging.getLogger(__name__)

#: Bump when the way dictionaries are made changes, to rebuild cached ones.
DICTIONARY_VERSION = 2


class ChoreoConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    start: Annotated[list[float], Field(min_length=2, max_length=2)]
    steps: list[StepConfig]


class SuiteDictionaryConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    variations: int = Field(3, ge=1)
    fps: float = Field(60.0, gt=0)
    threshold_deg: float = Field(7.0, gt=0)
    pose_gain: Annotated[list[float], Field(min_length=2, max_length=2)] = [0.85, 1.15]
    pose_jitter_deg: float = Field(3.0, ge=0)
    varied: Literal["performance", "parts"] = Field(
        "performance",
        description="recorded suite only: what the varied performances vary. `performance`: the tested "
        "sequence as performed, its cross-fades between recordings included (a rehearsal of the show, as the "
        "paper's dictionary was); `parts`: only the recordings' time ranges it plays, so the cross-fades are in "
        "no dictionary recording (docs/estimation.md, 'The cross-fades')",
    )


class RecordedSequence(BaseModel):
    """One tested sequence: segments of recordings (paths relative to `mocap_dir`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    start: Annotated[list[float], Field(min_length=2, max_length=2)]
    yaw_deg: float = 0.0
    segments: Annotated[list[BvhSegment], Field(min_length=1)]


class RecordedSuiteConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    mocap_dir: str
    blend_s: float = Field(0.5, ge=0, le=5)
    scenarios: dict[str, Annotated[list[RecordedSequence], Field(min_length=1)]]


class SuiteConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str
    sequence_s: float = Field(5.0, gt=0)
    sequences: int = Field(2, ge=1)
    stage: StageConfig = StageConfig()
    realism: RealismConfig = RealismConfig()
    subjects: dict[str, BodyConfig]
    scenarios: dict[str, ChoreoConfig]
    dictionary: SuiteDictionaryConfig = SuiteDictionaryConfig()
    recorded: RecordedSuiteConfig | None = None
    held_out: HeldOutSuiteConfig | None = None

    def recorded_available(self) -> bool:
        return self.recorded is not None and Path(self.recorded.mocap_dir).is_dir()

    def held_out_available(self) -> bool:
        return self.held_out is not None and self.held_out.available()


Protocol = Literal["held-out", "varied-copies", "procedural"]
#: Which body estimates a subject: `true` her own; `default` the default phenotype (what a
#: crew has before it knows her shape); `fitted` the default one fitted to the first
#: BODY_FIT_SECONDS of her first sequence (`vfs body fit`), her dictionary rebuilt for it.
Bodies = Literal["true", "default", "fitted"]
#: Seconds of a subject's first sequence the `fitted` bodies are fitted to (a walk-in).
BODY_FIT_SECONDS = 3.0
#: The suite's protocols, the default first: the first whose data exists runs when none is asked for.
PROTOCOLS: tuple[Protocol, ...] = ("held-out", "varied-copies", "procedural")


def choose_protocol(suite: SuiteConfig, wanted: Protocol | None) -> tuple[Protocol, str | None]:
    """The protocol to run and, when it is not the default, why. `wanted` None takes the
    first of PROTOCOLS whose data exists; a protocol asked for whose data is missing is a
    ValueError that says where the data was looked for."""
    where = {
        "held-out": suite.held_out.takes_dir if suite.held_out is not None else None,
        "varied-copies": suite.recorded.mocap_dir if suite.recorded is not None else None,
    }
    ready = {
        "held-out": suite.held_out_available(),
        "varied-copies": suite.recorded_available(),
        "procedural": True,
    }
    if wanted is not None:
        if not ready[wanted]:
            found = where[wanted]
            raise ValueError(
                f"protocol {wanted}: "
                + (f"no folder {found}" if found else f"the suite file has no `{wanted.replace('-', '_')}` section")
                + f"; run another protocol ({', '.join(p for p in PROTOCOLS if ready[p])})"
            )
        return wanted, None
    for p in PROTOCOLS:
        if ready[p]:
            skipped = [f"{q} (no {where[q]})" for q in PROTOCOLS[: PROTOCOLS.index(p)] if where[q]]
            return p, (f"protocol {p}: the data of {', '.join(skipped)} is missing" if skipped else None)
    raise AssertionError("procedural is always ready")


def describe_protocol(suite: SuiteConfig, protocol: Protocol) -> str:
    """The protocol in words, for the tables' titles."""
    if protocol == "held-out":
        assert suite.held_out is not None
        return suite.held_out.describe()
    if protocol == "varied-copies":
        what = "the sequence as performed" if suite.dictionary.varied == "performance" else "its recordings' parts"
        return (
            f"varied-copies: dictionaries from the other shared recordings plus {suite.dictionary.variations} "
            f"varied copies of {what}"
        )
    return "procedural: dictionaries from other procedural performances of every scenario"


def load_suite(path: Path) -> SuiteConfig:
    """Parse a suite file; `recorded.mocap_dir` is made absolute (relative to the file)."""
    if not path.is_file():
        raise FileNotFoundError(f"suite file {path} does not exist")
    try:
        suite = SuiteConfig.model_validate(yaml.safe_load(path.read_text()))
    except ValidationError as exc:
        raise ValueError(describe_validation_error(str(path), "suite", exc)) from None
    if suite.recorded is not None:
        mocap = (path.parent / suite.recorded.mocap_dir).resolve()
        suite = suite.model_copy(update={"recorded": suite.recorded.model_copy(update={"mocap_dir": str(mocap)})})
    if suite.held_out is not None:
        takes = (path.parent / suite.held_out.takes_dir).resolve()
        suite = suite.model_copy(update={"held_out": suite.held_out.model_copy(update={"takes_dir": str(takes)})})
    return suite


def _gait(rng: np.random.Generator) -> GaitConfig:
    return GaitConfig(
        speed_mps=float(rng.uniform(0.95, 1.25)),
        stride_s=float(rng.uniform(0.95, 1.15)),
        hip_swing_deg=float(rng.uniform(18, 26)),
        knee_swing_deg=float(rng.uniform(40, 50)),
        arm_swing_deg=float(rng.uniform(10, 20)),
        elbow_deg=float(rng.uniform(8, 16)),
        pelvis_yaw_deg=float(rng.uniform(3, 7)),
    )


def _seed(*parts: object) -> int:
    return int(hashlib.sha256("/".join(map(str, parts)).encode()).hexdigest()[:8], 16)


def performance(
    suite: SuiteConfig, subject: str, scenario: str, variant: str, index: int, *, for_dictionary: bool
) -> Scenario:
    """One performance of a choreography. Test sequences and dictionary recordings draw
    their gait, pose amplitudes, hold times and start from different seeds."""
    rng = np.random.default_rng(_seed(suite.name, subject, scenario, variant, index))
    ch = suite.scenarios[scenario]
    steps = [
        s.model_copy(update={"hold_s": s.hold_s * float(rng.uniform(0.85, 1.15))}) if s.pose else s for s in ch.steps
    ]
    start = [ch.start[0] + float(rng.uniform(-0.1, 0.1)), ch.start[1] + float(rng.uniform(-0.1, 0.1))]
    if for_dictionary:
        lo, hi = suite.dictionary.pose_gain
        gain, jitter = float(rng.uniform(lo, hi)), suite.dictionary.pose_jitter_deg
    else:
        gain, jitter = float(rng.uniform(0.92, 1.08)), 1.5
    proc = ProceduralConfig(
        start=start,
        steps=steps,
        gait=_gait(rng),
        pose_gain=gain,
        pose_jitter_deg=jitter,
        pose_seed=int(rng.integers(1 << 30)),
    )
    return Scenario(
        name=f"{subject}-{scenario}-{variant}{index}",
        seed=_seed("render", subject, scenario, variant, index) % 100_000,
        duration_s=None if for_dictionary else suite.sequence_s,
        background_s=0.5,
        body=suite.subjects[subject],
        motion=MotionConfig(procedural=proc),
        stage=suite.stage,
        realism=suite.realism,
    )


def recorded_performance(suite: SuiteConfig, subject: str, scenario: str, index: int) -> Scenario:
    """Tested sequence `index` of a recorded scenario, with absolute BVH paths."""
    rec = suite.recorded
    assert rec is not None
    seq = rec.scenarios[scenario][index]
    segments = [seg.model_copy(update={"path": str(Path(rec.mocap_dir) / seg.path)}) for seg in seq.segments]
    for seg in segments:
        if not Path(seg.path).is_file():
            raise FileNotFoundError(f"suite {suite.name!r}, {scenario} sequence {index}: no recording {seg.path}")
    motion = BvhMotionConfig(segments=segments, start=seq.start, yaw_deg=seq.yaw_deg, blend_s=rec.blend_s)
    return Scenario(
        name=f"{subject}-{scenario}-seq{index}",
        seed=_seed("render", subject, scenario, "rec", index) % 100_000,
        duration_s=None,
        background_s=0.5,
        body=suite.subjects[subject],
        motion=MotionConfig(bvh=motion),
        stage=suite.stage,
        realism=suite.realism,
    )


def tested_spans(scenario: Scenario) -> dict[Path, list[tuple[float, float | None]]]:
    """Per recording, the time ranges (s) a recorded performance plays."""
    spans: dict[Path, list[tuple[float, float | None]]] = {}
    assert scenario.motion.bvh is not None
    for seg in scenario.motion.bvh.segments:
        spans.setdefault(Path(seg.path).resolve(), []).append((seg.start_s, seg.end_s))
    return spans


def untested_parts(motion: Motion, spans: list[tuple[float, float | None]], margin_s: float) -> list[Motion]:
    """The runs of `motion`'s frames outside every span (widened by `margin_s`), as motions."""
    t = np.arange(motion.num_frames) * motion.frame_time
    keep = np.ones(motion.num_frames, dtype=bool)
    for a, b in spans:
        keep &= ~((t >= a - margin_s) & (t <= (np.inf if b is None else b) + margin_s))
    parts = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
    for lo, hi in zip(edges[::2], edges[1::2], strict=True):
        if hi - lo >= 2:
            src = f"{motion.source}@{lo * motion.frame_time:.3f}:{hi * motion.frame_time:.3f}"
            parts.append(Motion(motion.local_rotations[lo:hi], motion.root_positions[lo:hi], motion.frame_time, src))
    return parts


def one_numba_thread() -> None:
    """Each suite worker runs numba on one thread (the workers are the parallelism). Set
    with `numba.set_num_threads`, not the NUMBA_NUM_THREADS environment variable: a worker
    is forked from a parent whose numba threads may already run, and numba refuses to
    compile anything once that variable disagrees with them."""
    import numba

    numba.set_num_threads(1)


def _render_one(args: tuple[dict, str, str]) -> str:
    scenario_json, out_dir, cache_dir = args
    one_numba_thread()
    from app.cache import cached_body
    from app.synth import render_scenario

    sc = Scenario.model_validate(scenario_json)
    out = Path(out_dir)
    stamp = out / "synth.json"
    from estimator.synth.render import RENDER_VERSION

    key = hashlib.sha256(json.dumps([scenario_json, RENDER_VERSION], sort_keys=True).encode()).hexdigest()
    if stamp.is_file() and json.loads(stamp.read_text()).get("scenario_key") == key:
        return out_dir
    body, _ = cached_body(Path(cache_dir), sc.body.phenotype(), sc.body.match_faces)
    summary = render_scenario(sc, Path("."), body, out)
    summary["scenario_key"] = key
    stamp.write_text(json.dumps(summary, indent=2) + "\n")
    return out_dir


def _write(f: Any, record: dict[str, Any]) -> None:
    f.write(json.dumps(record, separators=(",", ":")) + "\n")


def _estimate_one(args: tuple[str, str, str, str, int, float, dict[str, Any]]) -> dict[str, Any]:
    foot, body_path, dict_path, out_path, every, start_heading_deg, estimator = args
    one_numba_thread()
    from app.estimate import run_estimation
    from app.records import estimate_record
    from app.video import read_frames
    from estimator.body import Body
    from estimator.camera import CameraSet
    from estimator.dictionary import PostureDictionary

    folder = Path(foot)
    body = Body.load(body_path)
    d = PostureDictionary.load(dict_path)
    cams = CameraSet.load(folder / "cameras.json")
    bgs = {c.name: read_frames(folder / f"background_{c.name}.mkv", 30) for c in cams.cameras}
    names = body.skeleton.names
    # Written aside and moved into place: an interrupted run leaves the last whole file,
    # and a work folder copied with hard links (cp -al) keeps the original's estimates.
    part = Path(out_path).with_suffix(".part")
    with open(part, "w") as f:
        res = run_estimation(
            body,
            d,
            cams,
            EstimatorConfig.model_validate(
                estimator | {"posture_every": every, "initial_heading_deg": start_heading_deg}
            ),
            {c.name: folder / f"{c.name}.mkv" for c in cams.cameras},
            bgs,
            lambda e: _write(f, estimate_record(e, names)),
            observe="inline",  # the workers are the parallelism (every plan gives the same estimates)
        )
    part.replace(out_path)
    return {"footage": foot, "estimates": out_path, **res}


def recorded_dictionary_motions(
    suite: SuiteConfig, body: Body, test: Scenario, sources: dict[Path, Motion]
) -> list[Motion]:
    """A tested recorded sequence's dictionary recordings: every shared recording with the
    sequence's frames cut out (plus a margin), and `variations` varied performances
    (estimator/synth/variation.py), all at the dictionary rate. What is varied is
    `suite.dictionary.varied`: the sequence as performed, its cross-fades included (the
    default: a rehearsal of the show), or only the recordings' time ranges it plays.

    Args:
        body: the subject's body (its skeleton and standing hip height place the performance).
        sources: every shared recording retargeted to `body.skeleton` at the dictionary rate,
            by resolved path.
    """
    from estimator.synth.scenario import motion_for
    from estimator.synth.variation import vary_motion

    rec = suite.recorded
    assert rec is not None
    spans = tested_spans(test)
    missing = [p for p in spans if p not in sources]
    if missing:
        raise FileNotFoundError(f"tested recordings outside {rec.mocap_dir}: {missing}")
    margin = 1.0 / suite.dictionary.fps
    motions: list[Motion] = []
    for path, motion in sources.items():
        motions += untested_parts(motion, spans.get(path, []), margin) if path in spans else [motion]
    rng = np.random.default_rng(_seed(suite.name, test.name, "variations"))
    gain = (suite.dictionary.pose_gain[0], suite.dictionary.pose_gain[1])
    jitter = suite.dictionary.pose_jitter_deg
    if suite.dictionary.varied == "performance":
        performed = motion_for(test, body.skeleton, body.hb, Path("."))
        for _ in range(suite.dictionary.variations):
            motions.append(vary_motion(performed, rng, gain, jitter, fps=suite.dictionary.fps))
        return motions
    for path, ranges in spans.items():
        src = sources[path]
        for a, b in ranges:
            i0 = round(a * suite.dictionary.fps)
            i1 = src.num_frames if b is None else min(src.num_frames, round(b * suite.dictionary.fps) + 1)
            part = Motion(src.local_rotations[i0:i1], src.root_positions[i0:i1], src.frame_time, src.source)
            for _ in range(suite.dictionary.variations):
                motions.append(vary_motion(part, rng, gain, jitter))
    return motions


def shared_recordings(suite: SuiteConfig) -> list[Path]:
    """Every BVH file under the recorded suite's `mocap_dir`, sorted."""
    assert suite.recorded is not None
    files = sorted(Path(suite.recorded.mocap_dir).rglob("*.bvh"))
    if not files:
        raise FileNotFoundError(f"no BVH files under {suite.recorded.mocap_dir}")
    return files


def retargeted_sources(files: list[Path], skeleton: Skeleton, fps: float) -> dict[Path, Motion]:
    """Each recording retargeted to `skeleton` and resampled to `fps`, by resolved path."""
    from estimator.bvh import read_bvh
    from estimator.retarget import retarget

    return {f.resolve(): retarget(read_bvh(f), skeleton).resample(fps) for f in files}


@dataclass(frozen=True)
class SuiteSpeed:
    """How fast one interval's run went: the median and the mean over posture frames of the
    posture fit's time (ms; with `beyond.clear_score` the two differ, and the mean is what
    a show's fit must keep up with), and the median over sequences of the pipeline's frames
    per second against the cameras' rate (the real-time factor: 1 keeps up)."""

    posture_ms: float
    pipeline_fps: float
    realtime_factor: float
    posture_mean_ms: float

    def describe(self) -> str:
        return (
            f"posture fit median {self.posture_ms:.1f} ms (mean {self.posture_mean_ms:.1f}) a posture frame, "
            f"pipeline median {self.pipeline_fps:.1f} fps = {self.realtime_factor:.2f}x real time"
        )


def suite_speed(estimates: list[Path], pipeline_fps: list[float], camera_fps: float) -> SuiteSpeed:
    """SuiteSpeed from the runs' estimates files (their `timings_ms.posture`, or
    its `posture_fit` where it has one, on the frames with `posture_estimated`) and each
    run's pipeline fps."""
    posture: list[float] = []
    for path in estimates:
        with open(path) as f:
            for line in f:
                r = json.loads(line)
                timings = r.get("timings_ms", {})
                if r.get("posture_estimated") and "posture" in timings:
                    # the fit's own time, without the wait for a fit on another thread
                    posture.append(timings.get("posture_fit", timings["posture"]))
    fps = float(np.median(pipeline_fps)) if pipeline_fps else float("nan")
    if not posture:
        return SuiteSpeed(float("nan"), fps, fps / camera_fps, float("nan"))
    return SuiteSpeed(float(np.median(posture)), fps, fps / camera_fps, float(np.mean(posture)))


def suite_sequences(suite: SuiteConfig, protocol: Protocol) -> list[Scenario]:
    """The tested sequences of a protocol, subject by subject, named `{subject}-{scenario}-seq{i}`."""
    if protocol == "held-out":
        ho = suite.held_out
        assert ho is not None
        return [
            held_out_performance(
                ho, subj, bc, sc, i, suite.stage, suite.realism, _seed("render", subj, sc, "held-out", i) % 100_000
            )
            for subj, bc in suite.subjects.items()
            for sc, seqs in ho.scenarios.items()
            for i in range(len(seqs))
        ]
    if protocol == "varied-copies":
        assert suite.recorded is not None
        return [
            recorded_performance(suite, subj, sc, i)
            for subj in suite.subjects
            for sc, seqs in suite.recorded.scenarios.items()
            for i in range(len(seqs))
        ]
    return [
        performance(suite, subj, sc, "seq", i, for_dictionary=False)
        for subj in suite.subjects
        for sc in suite.scenarios
        for i in range(suite.sequences)
    ]


def fit_suite_body(
    footage: Path, start: Body, dictionary: Path, config: EstimatorConfig, start_heading_deg: float, cache_dir: Path
) -> BodyFit:
    """`start` fitted to the first BODY_FIT_SECONDS of a rendered suite sequence (app/body_fit.py)."""
    from app.body_fit import fit_body
    from app.cache import anny_model_path
    from app.video import frame_sets, read_frames
    from estimator.body import PhenotypeModel
    from estimator.camera import CameraSet
    from estimator.dictionary import PostureDictionary

    cams = CameraSet.load(footage / "cameras.json")
    n_bg = config.silhouette.background_frames
    bgs = {c.name: read_frames(footage / f"background_{c.name}.mkv", n_bg) for c in cams.cameras}
    videos = {c.name: footage / f"{c.name}.mkv" for c in cams.cameras}
    cfg = config.model_copy(update={"initial_heading_deg": start_heading_deg})
    fps = cams.cameras[0].fps
    return fit_body(
        PhenotypeModel(anny_model_path(cache_dir)),
        start,
        PostureDictionary.load(dictionary),
        cams,
        cfg,
        bgs,
        lambda: frame_sets(videos, fps),
        BODY_FIT_SECONDS,
    )


def _fit_one(args: tuple[str, str, str, dict[str, Any], float, str, str]) -> dict[str, Any]:
    """A suite worker: the body fit of one subject (`fit_suite_body`), saved; its summary."""
    footage, start_path, dict_path, estimator, heading, cache_dir, out = args
    from estimator.body import Body

    fitted = fit_suite_body(
        Path(footage),
        Body.load(start_path),
        Path(dict_path),
        EstimatorConfig.model_validate(estimator),
        heading,
        Path(cache_dir),
    )
    fitted.body.save(out)
    return fitted.summary()


class UnknownSequenceError(ValueError):
    """A sequence asked for by name that the suite's protocol does not have."""


class WorkFolderBusyError(RuntimeError):
    """Another `vfs evaluate-suite` holds the work folder."""


@contextlib.contextmanager
def work_folder_lock(work: Path) -> Iterator[None]:
    """Hold `work` for one suite run. Two runs in one folder would write the same
    estimates files at once (each opens them for writing) and tabulate each other's
    half-written lines, silently; so the second one stops at once instead. An advisory
    lock (flock) on `work/.suite.lock`: the system drops it when the process ends, however
    it ends, so a killed run never leaves the folder locked."""
    work.mkdir(parents=True, exist_ok=True)
    path = work / ".suite.lock"
    if path.exists() and path.stat().st_nlink > 1:
        # A folder copied with hard links (cp -al) shares the lock file of the one it was
        # copied from, and the flock with it: this folder gets a lock file of its own.
        path.unlink()
    with open(path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            raise WorkFolderBusyError(
                f"{work} is in use by another `vfs evaluate-suite` (pid {holder}): two runs in one work folder "
                "overwrite each other's estimates and tables. Wait for it to finish, or give this run another --work."
            ) from None
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def run_suite(
    suite: SuiteConfig,
    work: Path,
    cache_dir: Path,
    intervals: list[int],
    workers: int = 2,
    echo: Callable[[str], None] = print,
    protocol: Protocol = "procedural",
    estimator: EstimatorConfig | None = None,
    profile: str = "paper v1",
    bodies: Bodies = "true",
    sequences: list[str] | None = None,
) -> dict[int, list[Any]]:
    """Render, build dictionaries, estimate; returns per interval the table rows, under
    `protocol` (see the module's docstring; `choose_protocol` picks one whose data exists).
    `estimator`: the parameters of every run (default: the defaults); its posture_every
    and initial_heading_deg are replaced by the interval and each sequence's start heading;
    `profile` names them in the tables' titles. `bodies`: which body estimates each
    subject (`Bodies`); the estimates and tables of other than her own are kept apart
    (`_default-body`, `_fitted-body` in their names). `sequences`: estimate and tabulate
    only these (names as in the table, e.g. H-M3-seq0; a study of a few sequences), and
    write the tables as `table_every<N>_partial.json`, naming them.
    Raises WorkFolderBusyError when another run holds `work`, UnknownSequenceError for a
    sequence name the protocol does not have."""
    with work_folder_lock(work):
        from app.cache import cached_body
        from app.evaluate import evaluate_files
        from estimator.body import Body, Phenotype
        from estimator.dictionary import build_dictionary
        from estimator.evaluation import FAILURE_THRESHOLD_M, format_table, table_rows
        from estimator.skeleton import DEFAULT_POSTURE_JOINTS
        from estimator.synth.scenario import motion_for

        title = describe_protocol(suite, protocol)
        echo(f"suite {suite.name}, protocol {title}")
        tests = suite_sequences(suite, protocol)
        if sequences:
            unknown = sorted(set(sequences) - {t.name for t in tests})
            if unknown:
                raise UnknownSequenceError(
                    f"--sequences: {', '.join(unknown)} not in the {protocol} suite; its sequences: "
                    + ", ".join(t.name for t in tests)
                )
            tests = [t for t in tests if t.name in sequences]
            echo(f"only {len(tests)} of its sequences: {', '.join(t.name for t in tests)}")
        for bc in suite.subjects.values():
            cached_body(cache_dir, bc.phenotype(), bc.match_faces)  # build bodies once, before forking
        jobs = [(t.model_dump(), str(work / t.name), str(cache_dir)) for t in tests]
        echo(f"rendering {len(jobs)} sequences (cached ones are skipped) ...")
        with ProcessPoolExecutor(workers) as pool:
            for i, done in enumerate(pool.map(_render_one, jobs), start=1):
                echo(f"  [{i}/{len(jobs)}] {Path(done).name}")

        # The show's start heading is configuration the crew gives (where she faces as she
        # enters), as the standing start posture is in the paper (4.3).
        from estimator.synth.scenario import heading_deg

        start_heading: dict[str, float] = {}
        for t in tests:
            bc = suite.subjects[t.name.split("-")[0]]
            own, _ = cached_body(cache_dir, bc.phenotype(), bc.match_faces)
            start_heading[t.name] = heading_deg(motion_for(t, own.skeleton, own.hb, Path(".")).local_rotations[0, 0])

        retargeted: dict[str, dict[Path, Motion]] = {}  # subject + body tag -> the shared recordings on her rig

        def ensure_dictionary(subj: str, body: Body, t: Scenario | None, tag: str) -> Path:
            """The dictionary of subject `subj` (of test `t` under varied-copies) for `body`,
            built unless the cached one was made the same way."""
            name = (f"dictionary_{t.name}" if t is not None else f"dictionary_{subj}") + tag
            path = work / f"{name}.npz"
            # The camera rig and the realism make no difference to a dictionary.
            key_src: list[Any] = [
                suite.model_dump(mode="json", exclude={"stage", "realism"}),
                protocol,
                subj,
                name,
                DICTIONARY_VERSION,
            ]
            if tag:
                key_src.append(asdict(body.phenotype))
            key = hashlib.sha256(json.dumps(key_src, sort_keys=True).encode()).hexdigest()
            stamp = path.with_suffix(".key")
            if path.is_file() and stamp.is_file() and stamp.read_text() == key:
                return path
            if protocol == "held-out":
                assert suite.held_out is not None
                takes = rehearsal_files(suite.held_out)
                motions = list(retargeted_sources(takes, body.skeleton, suite.dictionary.fps).values())
            elif t is not None:
                # Retargeted once per body: every tested sequence of hers cuts her own parts out.
                key = subj + tag
                if key not in retargeted:
                    retargeted[key] = retargeted_sources(shared_recordings(suite), body.skeleton, suite.dictionary.fps)
                motions = recorded_dictionary_motions(suite, body, t, retargeted[key])
            else:
                motions = []
                for sc in suite.scenarios:
                    for v in range(suite.dictionary.variations):
                        perf = performance(suite, subj, sc, "dict", v, for_dictionary=True)
                        m = motion_for(perf, body.skeleton, body.hb, Path("."))
                        motions.append(m.resample(suite.dictionary.fps))
            d = build_dictionary(
                body.skeleton, motions, DEFAULT_POSTURE_JOINTS, math.radians(suite.dictionary.threshold_deg)
            )
            d.save(path)
            stamp.write_text(key)
            n_in = sum(m.num_frames for m in motions)
            echo(f"{name}: {n_in} poses from {len(motions)} recordings -> {d.num_prototypes} prototypes")
            return path

        estimator_cfg = estimator or EstimatorConfig()
        dict_paths: dict[str, Path] = {}  # test name -> dictionary
        body_paths: dict[str, Path] = {}
        for subj, bc in suite.subjects.items():
            mine = [t for t in tests if t.name.split("-")[0] == subj]
            body, body_paths[subj] = cached_body(
                cache_dir, bc.phenotype() if bodies == "true" else Phenotype(), bc.match_faces
            )
            tag = "" if bodies == "true" else "_default-body"
            if bodies == "fitted":
                first = mine[0]
                start_dict = ensure_dictionary(subj, body, first if protocol == "varied-copies" else None, tag)
                body_paths[subj] = work / f"body_fitted_{subj}.npz"
                # In a child: the fit runs the estimator (numba's threads), and a parent
                # whose threads run must not fork the estimating workers afterwards.
                fit_job = (
                    str(work / first.name),
                    str(cached_body(cache_dir, Phenotype(), bc.match_faces)[1]),
                    str(start_dict),
                    estimator_cfg.model_dump(mode="json"),
                    start_heading[first.name],
                    str(cache_dir),
                    str(body_paths[subj]),
                )
                with ProcessPoolExecutor(1) as pool:
                    summary = pool.submit(_fit_one, fit_job).result()
                body, tag = Body.load(body_paths[subj]), "_fitted-body"
                summary |= {"true_phenotype": asdict(bc.phenotype()), "fitted_on": first.name}
                body_paths[subj].with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
                echo(
                    f"{subj}: body fitted on the first {BODY_FIT_SECONDS:g} s of {first.name}: "
                    + json.dumps(summary["phenotype"])
                )
            # varied-copies: one dictionary per tested sequence; otherwise one per subject.
            for seq in mine if protocol == "varied-copies" else [None]:
                path = ensure_dictionary(subj, body, seq, tag)
                for tt in mine:
                    if seq is None or tt.name == seq.name:
                        dict_paths[tt.name] = path

        tables: dict[int, list[Any]] = {}
        estimator_json = estimator_cfg.model_dump(mode="json")
        suffix = "" if bodies == "true" else f"_{bodies}-body"
        partial = "_partial" if sequences else ""
        for every in intervals:
            est_jobs = []
            for t in tests:
                subj = t.name.split("-")[0]
                out = work / t.name / f"estimates_every{every}{suffix}.jsonl"
                est_jobs.append(
                    (
                        str(work / t.name),
                        str(body_paths[subj]),
                        str(dict_paths[t.name]),
                        str(out),
                        every,
                        start_heading[t.name],
                        estimator_json,
                    )
                )
            echo(f"estimating {len(est_jobs)} sequences, posture every {every} frame(s) ...")
            fps = []
            with ProcessPoolExecutor(workers) as pool:
                for r in pool.map(_estimate_one, est_jobs):
                    fps.append(r["fps"])
            results: dict[str, list[Any]] = {}
            for t, job in zip(tests, est_jobs, strict=True):
                subj, sc, _ = t.name.split("-")
                gt = Path(job[0]) / "ground_truth.jsonl"
                res = evaluate_files(t.name, Path(job[3]), gt, DEFAULT_POSTURE_JOINTS, FAILURE_THRESHOLD_M)
                results.setdefault(f"{subj}-{sc}", []).append(res)
            rows = table_rows(results)
            tables[every] = rows
            speed = suite_speed([Path(j[3]) for j in est_jobs], fps, suite.stage.fps)
            echo(
                f"\nprotocol {protocol}, profile {profile}, {bodies} bodies, posture every {every} frame(s) at "
                f"{suite.stage.fps:g} fps input; {speed.describe()} ({workers} worker processes)"
            )
            echo(format_table(rows))
            table = work / f"table_every{every}{suffix}{partial}.json"
            aside = table.with_suffix(".part")
            aside.write_text(
                json.dumps(
                    {
                        "protocol": protocol,
                        "protocol_title": title,
                        "profile": profile,
                        "bodies": bodies,
                        "every": every,
                        "speed": speed.__dict__,
                        "sequences": [t.name for t in tests],
                        "rows": [r.__dict__ for r in rows],
                    },
                    indent=2,
                )
                + "\n"
            )
            aside.replace(table)  # a hard-linked copy's table stays the original's
        return tables
