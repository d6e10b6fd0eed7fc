"""The `vfs` command line.

  vfs body build        build (or fetch from the cache) a phenotype-shaped body
  vfs dictionary build  cluster BVH recordings into a posture dictionary
  vfs synth             render a scenario: footage per camera + ground truth
  vfs preview           draw ground-truth joints on footage frames (PNG)
  vfs demo              build the default body and render the short demo show

Every command exits non-zero with a one-paragraph message on bad input.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import sys
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, cast

import typer
from tqdm import tqdm

from app.console.settings import Settings, get_settings
from estimator.body import Body
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate

if TYPE_CHECKING:
    from app.console.console import Console
    from app.console.outputs import OutputTarget
    from app.suite import Bodies, Protocol

log = logging.getLogger(__name__)

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Virtual fashion show: markerless motion capture.")
body_app = typer.Typer(no_args_is_help=True, help="Subject bodies.")
dict_app = typer.Typer(no_args_is_help=True, help="Posture dictionaries.")
app.add_typer(body_app, name="body")
app.add_typer(dict_app, name="dictionary")
cameras_app = typer.Typer(no_args_is_help=True, help="Camera sets in other tools' files (OpenCV, aniposelib/Pose2Sim).")
app.add_typer(cameras_app, name="cameras")

REPO_ROOT = Path(__file__).resolve().parent.parent


def _tick(bar: tqdm) -> None:
    bar.update(1)


def _fail(msg: str, code: int = 2) -> typer.Exit:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    return typer.Exit(code)


@app.callback()
def _main(verbose: Annotated[bool, typer.Option("--verbose", "-v", help="log more")] = False) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )


# ---------------------------------------------------------------------------- body


@body_app.command("build")
def body_build(
    out: Annotated[Path | None, typer.Option(help="also write the body here (.npz)")] = None,
    gender: Annotated[float, typer.Option(min=0, max=1, help="0 female .. 1 male")] = 0.0,
    age: Annotated[float, typer.Option(min=0, max=1)] = 0.5,
    muscle: Annotated[float, typer.Option(min=0, max=1)] = 0.5,
    weight: Annotated[float, typer.Option(min=0, max=1)] = 0.5,
    height: Annotated[float, typer.Option(min=0, max=1)] = 0.5,
    proportions: Annotated[float, typer.Option(min=0, max=1)] = 0.5,
    match_faces: Annotated[int, typer.Option(min=100, help="faces of the matching mesh")] = 2000,
    as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False,
) -> None:
    """Build the MakeHuman body (cmu_mb rig) for a phenotype; cached by phenotype."""
    from app.cache import cached_body
    from estimator.body import Phenotype

    t0 = time.perf_counter()
    ph = Phenotype(gender, age, muscle, weight, height, proportions)
    try:
        body, path = cached_body(get_settings().cache_dir, ph, match_faces)
    except (RuntimeError, ValueError, OSError) as exc:
        raise _fail(str(exc)) from None
    if out is not None:
        body.save(out)
        path = out
    summary = {
        "body": str(path),
        "joints": body.skeleton.num_joints,
        "full_faces": body.full.num_faces,
        "match_faces": body.match.num_faces,
        "hb_m": round(body.hb, 4),
        "height_m": round(float(body.full.vertices[:, 1].max()), 4),
        "seconds": round(time.perf_counter() - t0, 2),
    }
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        typer.echo(
            f"body {summary['body']}: {summary['joints']} joints, {summary['full_faces']} faces full, "
            f"{summary['match_faces']} matching, height {summary['height_m']} m, hb {summary['hb_m']} m "
            f"({summary['seconds']} s)"
        )


@body_app.command("fit")
def body_fit(
    footage: Annotated[
        Path, typer.Option(help="folder with <camera>.mkv and background_<camera>.mkv (the first seconds of a show)")
    ],
    cameras: Annotated[Path, typer.Option(help="camera set JSON")],
    out: Annotated[Path, typer.Option(help="the fitted body file (.npz)")],
    dictionary: Annotated[
        Path | None,
        typer.Option(help="posture dictionary built for --body (default: the demo show's, built for --body)"),
    ] = None,
    body: Annotated[Path | None, typer.Option(help="the body to start from (default: the default phenotype)")] = None,
    seconds: Annotated[float, typer.Option(min=0.5, help="seconds of footage from the start to fit to")] = 3.0,
    rounds: Annotated[int, typer.Option(min=1, max=5, help="posture-then-phenotype rounds")] = 2,
    sliders: Annotated[
        str,
        typer.Option(
            help="comma-separated sliders to fit; the others keep --body's values (fix what you know: age and "
            "height both set the stature, and silhouettes trade one for the other)"
        ),
    ] = "gender,age,muscle,weight,height,proportions",
    profile: Annotated[
        str | None, typer.Option(help="estimator profile for the posture: paper, best or a YAML")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False,
) -> None:
    """Fit the phenotype (gender, age, muscle, weight, height, proportions) to the
    silhouettes of the first seconds of footage, the posture estimated alongside; writes
    the body and says how well it fits and how sure it is of each slider (docs/estimation.md,
    "The body, fitted")."""
    from app.body_fit import fit_body
    from app.cache import anny_model_path, cached_body
    from app.console.demo import DEMO_SCENARIO, demo_dictionary
    from app.profiles import ProfileError, chosen_profile
    from app.video import VIDEO_SUFFIXES, background_clip, frame_sets, read_frames
    from estimator.body import Phenotype, PhenotypeModel, body_cache_key
    from estimator.camera import CameraSet, CameraSetError
    from estimator.synth.scenario import load_scenario

    settings = get_settings()
    try:
        cams = CameraSet.load(cameras)
        chosen = chosen_profile(profile, None)
    except (CameraSetError, ProfileError, FileNotFoundError, ValueError) as exc:
        raise _fail(str(exc)) from None
    if not footage.is_dir():
        raise _fail(f"--footage {footage}: no such folder")
    videos: dict[str, Path] = {}
    backgrounds: dict[str, list] = {}
    for c in cams.cameras:
        found = [footage / f"{c.name}{s}" for s in VIDEO_SUFFIXES if (footage / f"{c.name}{s}").is_file()]
        if not found:
            raise _fail(f"--footage {footage}: no video of camera {c.name} ({c.name}.mkv)")
        bg = background_clip(found[0], c.name)
        if bg is None:
            raise _fail(f"--footage {footage}: no empty-stage video of camera {c.name} (background_{c.name}.mkv)")
        videos[c.name] = found[0]
        backgrounds[c.name] = read_frames(bg, chosen.config.silhouette.background_frames)
    start = _load_body(body) if body is not None else cached_body(settings.cache_dir, Phenotype())[0]
    if dictionary is not None:
        d = _load_dictionary(dictionary)
    else:
        scenario, base = load_scenario(DEMO_SCENARIO)
        key = body_cache_key(start.phenotype, start.match.num_faces)
        d = _load_dictionary(demo_dictionary(start, scenario, base, settings.cache_dir / "fit" / f"demo_{key}.npz"))
    fps = cams.cameras[0].fps
    with tqdm(total=100, desc="body fit", unit="%", disable=as_json) as bar:

        def progress(x: float) -> None:
            bar.update(round(100 * x) - bar.n)

        try:
            fitted = fit_body(
                PhenotypeModel(anny_model_path(settings.cache_dir)),
                start,
                d,
                cams,
                chosen.config,
                backgrounds,
                lambda: frame_sets(videos, fps),
                seconds,
                rounds,
                [x.strip() for x in sliders.split(",") if x.strip()],
                progress,
            )
        except ValueError as exc:
            raise _fail(str(exc)) from None
    fitted.body.save(out)
    summary = {"body": str(out), **fitted.summary()}
    if as_json:
        typer.echo(json.dumps(summary))
        return
    r = fitted.result
    typer.echo(
        f"body {out}: height {summary['height_m']} m, hb {summary['hb_m']} m; similarity per camera "
        f"{r.start_score:.4f} with the start body, {r.fitted_score:.4f} fitted ({r.frames} posture frames)"
    )
    for s in r.sliders:
        typer.echo(f"  {s.name:<12} {s.value:.3f}   not told apart from {s.low:.2f}..{s.high:.2f}")


def _load_body(path: Path) -> Body:
    from estimator.body import Body

    try:
        return Body.load(path)
    except (ValueError, FileNotFoundError) as exc:
        raise _fail(str(exc)) from None


# ---------------------------------------------------------------------------- dictionary


@dict_app.command("build")
def dictionary_build(
    bvh: Annotated[
        list[str], typer.Option("--bvh", help="BVH recordings (repeat, or give folders); FILE@START:END takes seconds")
    ],
    out: Annotated[Path, typer.Option(help="dictionary file to write (.npz)")],
    body: Annotated[Path | None, typer.Option(help="body file; default: the cached default body")] = None,
    threshold_deg: Annotated[float, typer.Option(min=0.01, max=180, help="d1 clustering threshold")] = 7.0,
    fps: Annotated[float, typer.Option(min=1, help="common rate all recordings are resampled to")] = 60.0,
    joints: Annotated[str | None, typer.Option(help="comma-separated posture joints (default: the paper's 21)")] = None,
    joint_map: Annotated[Path | None, typer.Option(help="YAML joint map {rig joint: source joint}")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False,
) -> None:
    """Greedy clustering of recorded postures (paper section 2)."""
    from estimator.bvh import BvhError, read_bvh
    from estimator.dictionary import build_dictionary
    from estimator.retarget import Motion, load_joint_map, retarget
    from estimator.skeleton import DEFAULT_POSTURE_JOINTS

    t0 = time.perf_counter()
    files: list[Path] = []
    spans: dict[Path, tuple[float, float | None]] = {}
    for arg in bvh:
        spec, _, span = arg.partition("@")
        p = Path(spec)
        if p.is_dir():
            files += sorted(p.rglob("*.bvh"))
        elif p.is_file():
            files.append(p)
            if span:
                try:
                    start_txt, _, end_txt = span.partition(":")
                    spans[p] = (float(start_txt or 0.0), float(end_txt) if end_txt else None)
                except ValueError:
                    raise _fail(f"--bvh {arg}: the part after @ must be START:END in seconds") from None
        else:
            raise _fail(f"--bvh {p}: no such file or folder")
    if not files:
        raise _fail("no BVH files found in the given --bvh paths")
    if body is None:
        from app.cache import cached_body
        from estimator.body import Phenotype

        b, _ = cached_body(get_settings().cache_dir, Phenotype())
    else:
        b = _load_body(body)
    posture_joints = tuple(j.strip() for j in joints.split(",")) if joints else DEFAULT_POSTURE_JOINTS
    try:
        b.skeleton.indices(posture_joints)
        jm = load_joint_map(joint_map) if joint_map else None
    except ValueError as exc:
        raise _fail(str(exc)) from None
    motions = []
    n_input = 0
    for f in tqdm(files, desc="retarget", unit="file", disable=as_json):
        try:
            m = retarget(read_bvh(f), b.skeleton, jm).resample(fps)
        except (BvhError, ValueError) as exc:
            raise _fail(f"{f}: {exc}") from None
        if f in spans:
            a_s, b_s = spans[f]
            lo, hi = round(a_s * fps), m.num_frames if b_s is None else round(b_s * fps)
            if hi <= lo or lo >= m.num_frames:
                raise _fail(f"--bvh {f}@{a_s}:{b_s}: selects no frames of a {m.num_frames / fps:.2f} s recording")
            m = Motion(m.local_rotations[lo:hi], m.root_positions[lo:hi], m.frame_time, f"{f}@{a_s}:{b_s}")
        motions.append(m)
        n_input += m.num_frames
    bar = tqdm(total=n_input, desc="cluster", unit="pose", disable=as_json)

    def progress(i: int) -> None:
        bar.update(i - bar.n)

    d = build_dictionary(b.skeleton, motions, posture_joints, math.radians(threshold_deg), progress)
    bar.close()
    d.save(out)
    summary = {
        "out": str(out),
        "files": len(files),
        "fps": fps,
        "input_poses": n_input,
        "prototypes": d.num_prototypes,
        "threshold_deg": threshold_deg,
        "posture_joints": len(posture_joints),
        "seconds": round(time.perf_counter() - t0, 2),
    }
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        typer.echo(
            f"{summary['input_poses']} input poses from {len(files)} files at {fps:g} fps -> "
            f"{summary['prototypes']} prototypes (d1 > {threshold_deg:g} deg) in {summary['seconds']} s; wrote {out}"
        )


@dict_app.command("coverage")
def dictionary_coverage(
    dictionary: Annotated[Path, typer.Option(help="the dictionary (.npz)")],
    bvh: Annotated[list[Path], typer.Option("--bvh", help="recordings to check (repeat, or give folders)")],
    body: Annotated[Path | None, typer.Option(help="the dictionary's body; default: the cached default body")] = None,
    fps: Annotated[float, typer.Option(min=1, help="the rate the recordings are resampled to")] = 60.0,
    joint_map: Annotated[Path | None, typer.Option(help="YAML joint map {rig joint: source joint}")] = None,
    out: Annotated[Path | None, typer.Option(help="folder for coverage.json and coverage.png")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the report as JSON")] = False,
) -> None:
    """Does the dictionary cover these recordings? For every frame the nearest prototype by
    the joints in the body frame: the mean joint distance (cm) and the largest joint-angle
    difference, per recording, the frames furthest away by file and time, and a histogram."""
    from app.coverage_report import coverage_report, write_coverage
    from estimator.bvh import BvhError, read_bvh
    from estimator.dictionary import PostureDictionary
    from estimator.retarget import load_joint_map, retarget

    files: list[Path] = []
    for p in bvh:
        if p.is_dir():
            files += sorted(p.rglob("*.bvh"))
        elif p.is_file():
            files.append(p)
        else:
            raise _fail(f"--bvh {p}: no such file or folder")
    if not files:
        raise _fail("no BVH files found in the given --bvh paths")
    try:
        d = PostureDictionary.load(dictionary)
    except (ValueError, FileNotFoundError, OSError) as exc:
        raise _fail(f"--dictionary {dictionary}: {exc}") from None
    if body is None:
        from app.cache import cached_body
        from estimator.body import Phenotype

        b, _ = cached_body(get_settings().cache_dir, Phenotype())
    else:
        b = _load_body(body)
    try:
        jm = load_joint_map(joint_map) if joint_map else None
        motions = [
            retarget(read_bvh(f), b.skeleton, jm).resample(fps)
            for f in tqdm(files, desc="retarget", unit="file", disable=as_json)
        ]
        report, cov = coverage_report(d, b, motions)
    except (BvhError, ValueError) as exc:
        raise _fail(str(exc)) from None
    written = write_coverage(report, cov, out) if out is not None else []
    if as_json:
        typer.echo(json.dumps(report))
        return
    typer.echo(f"{d.num_prototypes} prototypes (d1 threshold {report['threshold_deg']:g} deg)")
    typer.echo("recording | frames | joint cm: median | p95 | max | beyond the threshold")
    for name, r in [*report["recordings"].items(), ("all", report["all"])]:
        typer.echo(
            f"{name} | {r['frames']} | {r['joint_cm_median']:.2f} | {r['joint_cm_p95']:.2f} | "
            f"{r['joint_cm_max']:.2f} | {r['beyond_threshold_share']:.1%}"
        )
    typer.echo("furthest frames:")
    for f in report["furthest"]:
        typer.echo(
            f"  {f['file']} at {f['time_s']:.2f} s: {f['joint_cm']:.2f} cm, {f['angle_deg']:.1f} deg "
            f"(nearest: prototype {f['nearest']['prototype']}, {f['nearest']['file']} frame {f['nearest']['frame']})"
        )
    for p in written:
        typer.echo(f"wrote {p}")


# ---------------------------------------------------------------------------- synth


def _synth(scenario_path: Path, out: Path, body_path: Path | None, quiet: bool) -> dict:
    from app.cache import cached_body
    from app.synth import render_scenario
    from estimator.bvh import BvhError
    from estimator.synth.scenario import ScenarioError, load_scenario

    try:
        scenario, base_dir = load_scenario(scenario_path)
    except (ScenarioError, FileNotFoundError) as exc:
        raise _fail(str(exc)) from None
    if body_path is not None:
        b = _load_body(body_path)
    else:
        b, _ = cached_body(get_settings().cache_dir, scenario.body.phenotype(), scenario.body.match_faces)
    bar = tqdm(desc=f"render {scenario.name}", unit="frame", disable=quiet)

    def progress(i: int, n: int) -> None:
        bar.total = n
        bar.update(i - bar.n)

    try:
        summary = render_scenario(scenario, base_dir, b, out, progress)
    except (BvhError, ValueError, FileNotFoundError) as exc:
        raise _fail(str(exc)) from None
    finally:
        bar.close()
    return summary


@app.command("synth")
def synth(
    scenario: Annotated[Path, typer.Option(help="scenario YAML (see configs/scenarios/)")],
    out: Annotated[Path, typer.Option(help="output folder")],
    body: Annotated[Path | None, typer.Option(help="body file; default: built from the scenario's phenotype")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False,
) -> None:
    """Render multi-camera footage of a scenario with ground truth."""
    summary = _synth(scenario, out, body, as_json)
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        typer.echo(
            f"{summary['frames']} frames x {len(summary['cameras'])} cameras ({summary['duration_s']:.2f} s at "
            f"{summary['fps']:g} fps) rendered in {summary['render_seconds']} s -> {out}"
        )


def _load_dictionary(path: Path) -> PostureDictionary:
    from estimator.dictionary import PostureDictionary

    try:
        return PostureDictionary.load(path)
    except (ValueError, FileNotFoundError) as exc:
        raise _fail(str(exc)) from None


@app.command("estimate")
def estimate(
    body: Annotated[Path, typer.Option(help="body file (vfs body build)")],
    dictionary: Annotated[Path, typer.Option(help="posture dictionary (vfs dictionary build)")],
    cameras: Annotated[Path, typer.Option(help="camera set JSON")],
    videos: Annotated[list[Path], typer.Option("--videos", help="one video per camera, named like the camera")],
    out: Annotated[Path, typer.Option(help="estimates, JSON Lines")],
    background: Annotated[
        list[Path] | None, typer.Option(help="empty-stage video per camera (default: background_<cam>.* beside)")
    ] = None,
    background_frames: Annotated[
        int | None, typer.Option(min=1, help="frames of the empty stage averaged (default: the config's)")
    ] = None,
    config: Annotated[
        Path | None, typer.Option(help="a YAML file of estimator settings (a profile of your own)")
    ] = None,
    profile: Annotated[
        str | None,
        typer.Option(help="estimator profile: paper (the default), best, or a YAML file (app/profiles.py)"),
    ] = None,
    posture_every: Annotated[int | None, typer.Option(min=1, help="posture on every n-th frame (paper: 4)")] = None,
    renderer: Annotated[str | None, typer.Option(help="raster | pyrender")] = None,
    bvh: Annotated[Path | None, typer.Option(help="also write the smoothed motion as BVH")] = None,
    observe: Annotated[
        str | None,
        typer.Option(
            help="where the cameras' foreground and tracking run beside the posture fit: process (a second "
            "process), thread, or inline (one frame after the other); default: chosen for the cores and interval"
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False,
) -> None:
    """Estimate position and posture on recorded footage (paper sections 3-4, 6.1)."""
    from app.cache import cached_index
    from app.estimate import run_estimation, write_smoothed_bvh
    from app.profiles import ProfileError, chosen_profile
    from app.records import estimate_record
    from app.schedule import ObserveMode
    from app.video import background_clip, read_frames, video_frame_count
    from estimator.camera import CameraSet, CameraSetError
    from estimator.config import EstimatorConfig

    if observe not in (None, "process", "thread", "inline"):
        raise _fail(f"--observe {observe}: choose process, thread or inline")
    b = _load_body(body)
    d = _load_dictionary(dictionary)
    try:
        cams = CameraSet.load(cameras)
        chosen = chosen_profile(profile, config)
        asked = {"posture_every": posture_every, "renderer": renderer}
        overrides = {k: v for k, v in asked.items() if v is not None}
        cfg = EstimatorConfig.model_validate(chosen.config.model_dump() | overrides)
    except (CameraSetError, ProfileError, FileNotFoundError, ValueError) as exc:
        raise _fail(str(exc)) from None
    by_cam: dict[str, Path] = {}
    for v in videos:
        name = v.stem
        if name not in cams.names:
            raise _fail(f"--videos {v}: its name {name!r} is no camera of {cameras} ({', '.join(cams.names)})")
        if not v.is_file():
            raise _fail(f"--videos {v}: no such file")
        by_cam[name] = v
    unused = [n for n in cams.names if n not in by_cam]
    if unused:
        cams = cams.subset(list(by_cam))
        if not cams.areas:
            raise _fail(f"no video for cameras {unused}, and the rest form no area of {cameras}")
    bg_paths: dict[str, Path] = {}
    for n, v in by_cam.items():
        given = [p for p in (background or []) if p.stem in (n, f"background_{n}")]
        found = given[0] if given else background_clip(v, n)
        if found is None:
            raise _fail(f"no empty-stage video for camera {n}: pass --background background_{n}.mkv")
        bg_paths[n] = found
    try:
        n_bg = background_frames or cfg.silhouette.background_frames
        backgrounds = {n: read_frames(p, n_bg) for n, p in bg_paths.items()}
    except ValueError as exc:
        raise _fail(str(exc)) from None
    total = min(video_frame_count(p) for p in by_cam.values())
    bar = tqdm(total=total or None, desc="estimate", unit="frame", disable=as_json)
    estimates = []
    names = b.skeleton.names
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w") as f:

        def on_estimate(e: Estimate) -> None:
            f.write(json.dumps(estimate_record(e, names), separators=(",", ":")) + "\n")
            estimates.append(e)

        try:
            where = cast("ObserveMode | None", observe)  # checked above
            index = cached_index(b, d, cfg, dictionary)  # beside the dictionary: built once
            result = run_estimation(
                b, d, cams, cfg, by_cam, backgrounds, on_estimate, lambda n: _tick(bar), where, index
            )
        except ValueError as exc:
            raise _fail(str(exc)) from None
        finally:
            bar.close()
    summary: dict[str, object] = dict(result)
    summary["realtime_factor"] = result["fps"] / cams.cameras[0].fps
    if bvh is not None:
        summary["bvh_frames"] = write_smoothed_bvh(b, estimates, 1.0 / cams.cameras[0].fps, bvh)
    summary |= {"out": str(out), "posture_every": cfg.posture_every, "profile": chosen.summary()}
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        typer.echo(
            f"{result['frames']} frame sets in {result['pipeline_seconds']:.1f} s of pipeline time: "
            f"{result['fps']:.1f} fps ({result['fps'] / cams.cameras[0].fps:.2f} x real time at "
            f"{cams.cameras[0].fps:g} fps), profile {chosen.name} v{chosen.version}, posture every "
            f"{cfg.posture_every} -> {out} "
            f"(decoding the videos took {result['decoding_seconds']:.1f} s more)"
        )


@app.command("evaluate")
def evaluate(
    estimates: Annotated[Path, typer.Option(help="estimates JSON Lines (vfs estimate)")],
    ground_truth: Annotated[Path, typer.Option(help="ground truth JSON Lines (vfs synth)")],
    scenario: Annotated[str | None, typer.Option(help="row name (default: the ground truth's folder)")] = None,
    threshold_m: Annotated[float, typer.Option(min=0.001, help="failure: largest joint error above this")] = 0.15,
    joints: Annotated[str | None, typer.Option(help="comma-separated joints (default: the paper's 21)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON instead of the table")] = False,
) -> None:
    """Failures as in the paper's Table 1, plus MPJPE."""
    from app.evaluate import evaluate_files
    from estimator.evaluation import format_table, table_rows
    from estimator.skeleton import DEFAULT_POSTURE_JOINTS

    names = tuple(j.strip() for j in joints.split(",")) if joints else DEFAULT_POSTURE_JOINTS
    row_name = scenario or ground_truth.parent.name
    try:
        result = evaluate_files(row_name, estimates, ground_truth, names, threshold_m)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        raise _fail(str(exc)) from None
    rows = table_rows({row_name: [result]})
    if as_json:
        typer.echo(json.dumps([r.__dict__ for r in rows]))
    else:
        typer.echo(format_table(rows))


@app.command("evaluate-suite")
def evaluate_suite(
    suite: Annotated[Path, typer.Option(help="suite YAML")] = REPO_ROOT / "configs" / "suite.yaml",
    work: Annotated[Path | None, typer.Option(help="folder for footage and estimates (cached)")] = None,
    every: Annotated[list[int] | None, typer.Option(help="posture intervals to run (default: 4 and 1)")] = None,
    workers: Annotated[int, typer.Option(min=1, help="processes")] = 2,
    protocol: Annotated[
        str | None,
        typer.Option(
            help="held-out (dictionaries from rehearsal takes, sequences from show takes: what a show meets), "
            "varied-copies (the earlier protocol: dictionaries hold varied copies of the tested sequence) or "
            "procedural; default: the first of these whose data exists"
        ),
    ] = None,
    procedural: Annotated[bool, typer.Option(help="the same as --protocol procedural")] = False,
    config: Annotated[
        Path | None,
        typer.Option(
            help="a YAML file of estimator settings for every sequence (a profile of your own); "
            "posture_every and initial_heading_deg are set by the suite"
        ),
    ] = None,
    profile: Annotated[
        str | None, typer.Option(help="estimator profile for every sequence: paper (the default), best, or a YAML file")
    ] = None,
    two_cameras: Annotated[
        bool,
        typer.Option(
            help="watch the area with its camera pair only (the show's rig), not also the facing pair "
            "(the paper's four-camera experiments; the suite file's stage.facing_pairs)"
        ),
    ] = False,
    bodies: Annotated[
        str,
        typer.Option(
            help="which body estimates each subject: true (her own), default (the default phenotype, her "
            "dictionary built for it) or fitted (the default one fitted to the first seconds of her first "
            "sequence, `vfs body fit`); the estimates and tables of default and fitted are kept apart"
        ),
    ] = "true",
    vary_parts: Annotated[
        bool,
        typer.Option(
            help="varied-copies protocol (implied): vary only the recordings' time ranges a sequence plays for its "
            "dictionary, so the cross-fades between them are in no dictionary recording (the suite file's "
            "dictionary.varied: parts; the default varies the sequence as performed); give it its own --work"
        ),
    ] = False,
    sequences: Annotated[
        list[str] | None,
        typer.Option(
            "--sequences",
            help="estimate and tabulate only these sequences (repeat the option; names as in the tables' files, "
            "e.g. H-M3-seq0): a quick study; the tables go to table_every<N>_partial.json",
        ),
    ] = None,
) -> None:
    """Render (cached), estimate and tabulate the benchmark suite (paper Table 1) under a
    protocol (configs/suite.yaml; docs/estimation.md, "The benchmark suite"): take-held-out
    when the shared rehearsal takes exist, and the table's title names the protocol."""
    from app.profiles import chosen_profile
    from app.suite import (
        PROTOCOLS,
        UnknownSequenceError,
        WorkFolderBusyError,
        choose_protocol,
        load_suite,
        run_suite,
    )

    if bodies not in ("true", "default", "fitted"):
        raise _fail(f"--bodies {bodies!r}: choose true, default or fitted")
    implied = [p for p, on in (("procedural", procedural), ("varied-copies", vary_parts)) if on]
    if protocol is not None and protocol not in PROTOCOLS:
        raise _fail(f"--protocol {protocol!r}: choose one of {', '.join(PROTOCOLS)}")
    asked = sorted({*implied, *([protocol] if protocol is not None else [])})
    if len(asked) > 1:
        raise _fail(f"--protocol, --procedural and --vary-parts ask for different protocols: {', '.join(asked)}")
    try:
        cfg = load_suite(suite)
        chosen = chosen_profile(profile, config)
        run, why = choose_protocol(cfg, cast("Protocol", asked[0]) if asked else None)
    except (ValueError, FileNotFoundError) as exc:
        raise _fail(str(exc)) from None
    if why:
        typer.echo(why)
    if two_cameras:
        cfg = cfg.model_copy(update={"stage": cfg.stage.model_copy(update={"facing_pairs": False})})
    if vary_parts:
        cfg = cfg.model_copy(update={"dictionary": cfg.dictionary.model_copy(update={"varied": "parts"})})
    settings = get_settings()
    from estimator.synth.stage import build_rig

    cams = len(build_rig(cfg.stage.spec()).cameras)  # in the default work folder's name
    try:
        run_suite(
            cfg,
            work or settings.cache_dir / "suite" / f"{cfg.name}-{run}-{cams}cams{'-parts' if vary_parts else ''}",
            settings.cache_dir,
            every or [4, 1],
            workers,
            typer.echo,
            run,
            chosen.config,
            f"{chosen.name} v{chosen.version}",
            cast("Bodies", bodies),
            sequences,
        )
    except (FileNotFoundError, WorkFolderBusyError, UnknownSequenceError) as exc:
        raise _fail(str(exc)) from None


@app.command("overlay")
def overlay(
    body: Annotated[Path, typer.Option(help="body file")],
    footage: Annotated[Path, typer.Option(help="folder with cameras.json and <cam>.mkv (vfs synth)")],
    estimates: Annotated[Path, typer.Option(help="estimates JSON Lines (vfs estimate)")],
    frames: Annotated[str, typer.Option(help="comma-separated frame numbers")],
    out: Annotated[Path, typer.Option(help="folder for the PNGs")],
) -> None:
    """PNGs with the estimated silhouette contour (white), the smoothed posture (yellow) and
    the ground truth (green, when the footage has it) on every camera (paper Fig. 4)."""
    from app.overlay import draw_overlays

    b = _load_body(body)
    try:
        paths = draw_overlays(b, footage, estimates, [int(x) for x in frames.split(",") if x.strip()], out)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        raise _fail(str(exc)) from None
    for p in paths:
        typer.echo(str(p))


@app.command("preview")
def preview(
    footage: Annotated[Path, typer.Option(help="folder written by `vfs synth`")],
    frames: Annotated[str, typer.Option(help="comma-separated frame numbers")],
    out: Annotated[Path, typer.Option(help="folder for the PNGs")],
    records: Annotated[Path | None, typer.Option(help="JSON Lines poses to draw (default: the ground truth)")] = None,
) -> None:
    """Save PNGs of footage frames with the joints drawn on every camera."""
    from app.preview import draw_poses

    try:
        wanted = [int(f) for f in frames.split(",") if f.strip()]
        paths = draw_poses(footage, wanted, out, records)
    except (ValueError, FileNotFoundError) as exc:
        raise _fail(str(exc)) from None
    for p in paths:
        typer.echo(str(p))


def _urls(settings: Settings, viewer_port: int | None) -> list[str]:
    """What `vfs serve` prints: the dashboard URL carries the token (the page keeps it and
    drops it from the address bar), as Jupyter does."""
    host = settings.host if settings.host not in ("0.0.0.0", "::") else "127.0.0.1"
    query = f"?token={settings.token}" if settings.token else ""
    urls = [
        f"dashboard:   http://{host}:{settings.port}/{query}",
        f"API docs:    http://{host}:{settings.port}/docs",
        f"pose stream: ws://{host}:{settings.port}/ws/pose",
    ]
    if viewer_port is not None:
        urls.append(f"3D view:     http://{host}:{settings.port}/viewer/ (from the dashboard's link)")
    if settings.token:
        urls.append(
            "token:       the dashboard URL's; kept in <data_dir>/console-token (or VFS_TOKEN). API clients "
            "send 'Authorization: Bearer <token>'"
        )
    else:
        urls.append("token:       none (VFS_NO_TOKEN): any local user or program may run shows")
    return urls


def _serve(
    settings: Settings, viewer: bool, demo: bool, t0: float, cameras: int = 2, outputs: list[OutputTarget] | None = None
) -> None:
    from app.console.server import resolve_access, serve

    try:
        settings = resolve_access(settings)
    except ValueError as exc:
        raise _fail(str(exc)) from None
    spec = None
    if demo:
        from app.console.demo import prepare_demo
        from app.console.store import Store

        store = Store(settings.db_path)
        bar: tqdm | None = None

        def progress(i: int, n: int) -> None:
            nonlocal bar
            if bar is None:
                bar = tqdm(total=n, desc="render demo footage", unit="frame")
            bar.update(i - bar.n)

        try:
            spec = prepare_demo(settings, store, typer.echo, progress, cameras)
        except ValueError as exc:
            raise _fail(str(exc)) from None
        if bar is not None:
            bar.close()
        store.close()

    def start_demo(console: Console) -> None:
        if spec is None:
            return
        show = console.create_show(spec)
        console.start_show(show["id"])
        typer.echo(
            f"demo show {show['id']} running ({cameras} cameras, profile {show['config']['profile']}), looping the "
            f"synthetic stage ({time.time() - t0:.1f} s after start)"
        )

    typer.echo("\n".join(_urls(settings, settings.viewer_port if viewer else None)))
    for target in outputs or []:
        typer.echo(f"pose out:    {target.protocol} udp://{target.host}:{target.port} (every show)")
    serve(settings, with_viewer=viewer, on_start=start_demo, outputs=outputs)


def _targets(vmc: list[str] | None, livelink: list[str] | None) -> list[OutputTarget]:
    """`--vmc` / `--livelink` HOST:PORT options as targets; a bad one stops with its reason."""
    from app.console.outputs import OutputTarget

    out = []
    for protocol, values in (("vmc", vmc or []), ("livelink", livelink or [])):
        for v in values:
            try:
                out.append(OutputTarget.parse(protocol, v))  # type: ignore[arg-type]
            except ValueError as exc:
                raise _fail(f"--{protocol} {v}: {exc}") from None
    return out


@app.command("serve")
def serve_cmd(
    demo: Annotated[bool, typer.Option(help="prepare (cached) and start the looping demo show")] = False,
    viewer: Annotated[bool, typer.Option(help="run the viser 3D view on VFS_VIEWER_PORT")] = True,
    cameras: Annotated[int, typer.Option(help="with --demo: the demo stage's cameras, 2 or 4")] = 2,
    vmc: Annotated[
        list[str] | None,
        typer.Option(help="also send every show's pose to this VMC receiver, HOST:PORT (repeatable; port 39539)"),
    ] = None,
    livelink: Annotated[
        list[str] | None,
        typer.Option(help="also send every show's pose as Live Link JSON to HOST:PORT (repeatable; port 54321)"),
    ] = None,
    cluster: Annotated[
        str | None,
        typer.Option(
            help="spread every show over a Ray cluster: auto (a local one) or ADDRESS of `ray start --head` "
            "(docs/cluster.md); default: this machine alone"
        ),
    ] = None,
) -> None:
    """The operator console: REST API, /ws/pose, dashboard and 3D view (settings from VFS_* environment
    variables: VFS_HOST, VFS_PORT, VFS_VIEWER_PORT, VFS_DATA_DIR, VFS_DATABASE, VFS_TOKEN, VFS_NO_TOKEN,
    VFS_ALLOWED_HOSTS, VFS_CACHE_DIR, VFS_CLUSTER). Without VFS_TOKEN the console uses its own token, generated on
    the first start into <data_dir>/console-token and printed in the dashboard URL."""
    settings = get_settings()
    if cluster is not None:
        settings = settings.model_copy(update={"cluster": cluster})
    if settings.cluster is not None:
        _join_cluster(settings.cluster)
    _serve(settings, viewer, demo, time.time(), cameras, _targets(vmc, livelink))


def _join_cluster(address: str) -> None:
    """Join the Ray cluster before the console starts, so that a wrong address or a missing
    Ray stops `vfs serve` with its reason instead of failing the first show."""
    try:
        from app.cluster.runner import connect
    except ImportError:
        raise _fail(
            "--cluster needs Ray: pip install '.[cluster]' (or pip install ray) into the console's environment"
        ) from None
    try:
        info = connect(address)
    except ConnectionError as exc:
        raise _fail(str(exc)) from None
    typer.echo(f"cluster:     Ray at {address}: {info['nodes']} node(s), {info['cpus']:g} CPUs")


@app.command("ip-cameras")
def ip_cameras_cmd(
    footage: Annotated[Path, typer.Argument(help="a footage folder: <camera>.mkv per camera (vfs synth's layout)")],
    fps: Annotated[float, typer.Option(help="frames a second each stream sends")] = 100.0,
    host: Annotated[str, typer.Option(help="the address to serve on (0.0.0.0: every network)")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="the TCP port (0: a free one)")] = 8554,
) -> None:
    """Serve recorded footage as live IP cameras (MJPEG over HTTP, one stream per camera, all on one
    clock, looping) until Ctrl-C, to rehearse a live show without cameras: give the URLs it prints
    as the show's live devices (and list them in VFS_LIVE_SOURCES). JPEG is lossy: for estimates to
    compare, replay the footage as a recorded show instead."""
    from app.ip_cameras import IpCameras, footage_videos

    try:
        videos = footage_videos(footage)
        cams = IpCameras(videos, fps, host, port)
    except (ValueError, OSError) as exc:
        raise _fail(f"ip-cameras: {exc}") from None
    with cams:
        typer.echo(f"serving {len(videos)} cameras at {fps:g} fps; a live source for a show:")
        typer.echo(json.dumps({"kind": "live", "devices": cams.urls}))
        with contextlib.suppress(KeyboardInterrupt):
            cams.closed.wait()


@app.command("synth-board")
def synth_board(
    out: Annotated[Path, typer.Option(help="folder for <camera>/viewNNN.png, board.json, cameras_truth.json")],
    pairs: Annotated[str, typer.Option(help="camera pairs of the default rig, comma-separated")] = "0,1",
    views: Annotated[int, typer.Option(min=4, max=500, help="hand-held board views")] = 48,
    floors: Annotated[int, typer.Option(min=1, max=20, help="views of the board on the floor (first: origin)")] = 6,
    seed: Annotated[int, typer.Option(help="random seed of the session")] = 1,
) -> None:
    """Render a ChArUco calibration session of the default rig with exact ground truth."""
    from app.calibrate import synth_board_footage

    try:
        pair_ids = tuple(int(p) for p in pairs.split(",") if p.strip())
    except ValueError:
        raise _fail(f"--pairs {pairs!r}: give pair numbers such as 0,1") from None
    bar = tqdm(desc="render board views", unit="image")

    def progress(i: int, n: int) -> None:
        bar.total = n
        bar.update(i - bar.n)

    summary = synth_board_footage(out, pair_ids, views, floors, seed, progress)
    bar.close()
    typer.echo(f"{summary['views']} views x {summary['cameras']} cameras -> {out} (ground truth: cameras_truth.json)")


@app.command("calibrate")
def calibrate_cmd(
    out: Annotated[
        Path, typer.Option(help="camera set to write (JSON), or the intrinsics file; the report goes beside it")
    ],
    images: Annotated[Path | None, typer.Option(help="folder with board.json and one image folder per camera")] = None,
    intrinsics_only: Annotated[
        bool,
        typer.Option(
            "--intrinsics-only",
            help="each camera's lens alone (K, distortion) from its own views: no shared views, no floor view",
        ),
    ] = False,
    intrinsics: Annotated[
        Path | None,
        typer.Option(help="an intrinsics file (--intrinsics-only) whose cameras keep their lenses as they are"),
    ] = None,
    scene_points: Annotated[
        Path | None,
        typer.Option(
            help="instead of board images: stage points measured in the world and their pixels per camera "
            "(points.json); needs --intrinsics"
        ),
    ] = None,
    fps: Annotated[float, typer.Option(min=1, max=1000, help="with --scene-points: the cameras' frame rate")] = 100.0,
    world_camera: Annotated[
        str | None,
        typer.Option(
            help="put the world frame on this camera (its centre the origin, its axes the world's) instead of the "
            "floor view; set the floor afterwards with `vfs cameras set-floor`"
        ),
    ] = None,
    truth: Annotated[Path | None, typer.Option(help="known camera set to compare with (synthetic footage)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the report as JSON")] = False,
) -> None:
    """Intrinsics and extrinsics of every camera from board images; world frame from the floor
    view (or on one camera, --world-camera). With --intrinsics-only the lenses alone; with
    --scene-points and --intrinsics the poses from measured stage points (docs/calibration.md)."""
    from app.calibrate import (
        calibrate_folder,
        calibrate_intrinsics_folder,
        compare_to_truth,
        load_intrinsics,
        save_intrinsics,
        write_report,
    )
    from estimator.calibration.intrinsics import CalibrationError
    from estimator.camera import CameraSet, CameraSetError

    if intrinsics_only and (
        intrinsics is not None or truth is not None or scene_points is not None or world_camera is not None
    ):
        raise _fail(
            "--intrinsics-only calibrates the lenses: it takes no --intrinsics, --scene-points, --world-camera or "
            "--truth"
        )
    if scene_points is not None and world_camera is not None:
        raise _fail("--scene-points give the world frame themselves: drop --world-camera")
    if scene_points is not None:
        _calibrate_from_scene_points(scene_points, intrinsics, images, out, fps, as_json)
        return
    if images is None:
        raise _fail("give --images (a folder of board images), or --scene-points with --intrinsics")
    bar = tqdm(desc="detect board", unit="image", disable=as_json)

    def progress(i: int, n: int) -> None:
        bar.total = n
        bar.update(i - bar.n)

    try:
        fixed = load_intrinsics(intrinsics) if intrinsics is not None else None
        report: Any = (
            calibrate_intrinsics_folder(images, progress)
            if intrinsics_only
            else calibrate_folder(images, progress, fixed=fixed, world_camera=world_camera)
        )
    except CalibrationError as exc:
        bar.close()
        raise _fail(f"{exc} (nothing written)") from None
    bar.close()
    (save_intrinsics if intrinsics_only else write_report)(report, out)
    summary = report.summary()
    if truth is not None:
        try:
            known = CameraSet.load(truth)
            if world_camera is not None:  # the truth in the world camera's frame too
                from estimator.calibration.floor import reframe

                known = reframe(known, known.camera(world_camera).T_cam_world)
            summary["truth"] = compare_to_truth(report.cameras, known)
        except (CameraSetError, FileNotFoundError, KeyError) as exc:
            raise _fail(f"--truth {truth}: {exc}") from None
    if as_json:
        typer.echo(json.dumps(summary))
        return
    typer.echo(
        "camera | views used | rejected | intrinsics rms px | fx px  | cx, cy px        | pose rms px | centre m"
    )
    for name, c in summary["cameras"].items():
        pose = f"{c['pose_rms_px']:11.3f} | {c['centre_m']}" if "pose_rms_px" in c else "          - | -"
        typer.echo(
            f"{name:6} | {c['views_used']:10} | {len(c['rejected']):8} | {c['intrinsics_rms_px']:17.3f} | "
            f"{c['fx_fy_px'][0]:7.2f} | {c['principal_point_px']!s:16} | {pose}"
        )
        for why, n in c["rejected_by_reason"].items():
            typer.echo(f"         rejected {n} x: {why}")
        methods = Counter(m.split("@")[0] for m in c["detected_by"].values())
        typer.echo("         found by: " + ", ".join(f"{m} {n}" for m, n in sorted(methods.items())))
    if "shared_views" in summary:
        typer.echo("shared views: " + ", ".join(f"{k} {v}" for k, v in summary["shared_views"].items()))
    for name, e in summary.get("truth", {}).items():
        typer.echo(
            f"{name} against the truth: focal {e['focal_err_pct']:+.3f} %, centre {e['centre_err_m'] * 100:.2f} cm, "
            f"rotation {e['rotation_err_deg']:.3f} deg"
        )
    typer.echo(f"wrote {out} and {out.with_suffix('.report.json')}")


def _calibrate_from_scene_points(
    points: Path, intrinsics: Path | None, images: Path | None, out: Path, fps: float, as_json: bool
) -> None:
    from app.calibrate import cameras_from_scene_points, load_intrinsics
    from estimator.calibration.intrinsics import CalibrationError

    if intrinsics is None or images is not None:
        raise _fail("--scene-points takes the lenses from --intrinsics (vfs calibrate --intrinsics-only), no --images")
    try:
        cams, report = cameras_from_scene_points(load_intrinsics(intrinsics), points, fps)
    except CalibrationError as exc:
        raise _fail(f"{exc} (nothing written)") from None
    cams.save(out)
    out.with_suffix(".report.json").write_text(json.dumps(report, indent=2) + "\n")
    if as_json:
        typer.echo(json.dumps(report))
        return
    typer.echo("camera | points used | left out | rms px | centre m")
    for name, c in report["cameras"].items():
        left_out = ", ".join(c["left_out"]) or "-"
        typer.echo(f"{name:6} | {c['points_used']:11} | {left_out:8} | {c['rms_px']:6.3f} | {c['centre_m']}")
    typer.echo(f"wrote {out} and {out.with_suffix('.report.json')}")


@cameras_app.command("import")
def cameras_import(
    file: Annotated[
        Path,
        typer.Argument(
            help="OpenCV FileStorage (.yml, .yaml, .xml), aniposelib/Pose2Sim .toml or Qualisys QTM .qca (.qca.txt)"
        ),
    ],
    out: Annotated[Path, typer.Option(help="camera set to write (JSON, docs/formats.md)")],
    fmt: Annotated[
        str | None, typer.Option("--format", help="opencv, toml or qca (default: from the file name)")
    ] = None,
    unit: Annotated[
        str | None, typer.Option(help="the file's length unit: m (the default) or mm; a .qca is always mm")
    ] = None,
    convention: Annotated[
        str | None,
        typer.Option(
            help="the file's poses: world-to-camera (OpenCV, anipose; the default) or camera-to-world; "
            "a .qca fixes its own"
        ),
    ] = None,
    fps: Annotated[float, typer.Option(min=1, max=1000, help="the cameras' frame rate")] = 100.0,
) -> None:
    """A camera set from a calibrated rig of another tool: metres, world-to-camera poses."""
    from app.camera_files import FORMATS, CameraFileError, format_of, import_cameras

    if fmt is not None and fmt not in FORMATS:
        raise _fail(f"--format {fmt!r}: use one of {', '.join(FORMATS)}")
    if unit not in (None, "m", "mm"):
        raise _fail(f"--unit {unit!r}: use m or mm")
    if convention not in (None, "world-to-camera", "camera-to-world"):
        raise _fail(f"--convention {convention!r}: use world-to-camera or camera-to-world")
    try:
        resolved = fmt or format_of(file)
        if resolved == "qca" and (unit, convention) != (None, None):
            raise CameraFileError(
                f"{file}: a Qualisys .qca gives millimetres and QTM's poses, converted as they are: "
                "drop --unit and --convention"
            )
        cams = import_cameras(
            file, cast(Any, resolved), cast(Any, unit or "m"), cast(Any, convention or "world-to-camera"), fps
        )
    except CameraFileError as exc:
        raise _fail(f"{exc} (nothing written)") from None
    cams.save(out)
    for c in cams.cameras:
        typer.echo(
            f"{c.name}: {c.size_wh[0]}x{c.size_wh[1]}, fx {c.K[0, 0]:.1f} px, centre {c.center_world.round(3)} m"
        )
    typer.echo(f"wrote {out}")


@cameras_app.command("export")
def cameras_export(
    cameras: Annotated[Path, typer.Argument(help="a camera set (JSON)")],
    out: Annotated[Path, typer.Option(help="file to write (.yml/.yaml/.xml for opencv, .toml)")],
    fmt: Annotated[str | None, typer.Option("--format", help="opencv or toml (default: from the suffix)")] = None,
) -> None:
    """A camera set as OpenCV FileStorage or aniposelib/Pose2Sim TOML (metres, world-to-camera)."""
    from app.camera_files import EXPORT_FORMATS, CameraFileError, export_cameras
    from estimator.camera import CameraSet, CameraSetError

    if fmt is not None and fmt not in EXPORT_FORMATS:
        raise _fail(f"--format {fmt!r}: use one of {', '.join(EXPORT_FORMATS)}")
    try:
        cams = CameraSet.load(cameras)
        export_cameras(cams, out, cast(Any, fmt))
    except (CameraFileError, CameraSetError, FileNotFoundError) as exc:
        raise _fail(f"{exc} (nothing written)") from None
    typer.echo(f"wrote {out} ({len(cams.cameras)} cameras)")


@cameras_app.command("set-floor")
def cameras_set_floor(
    cameras: Annotated[Path, typer.Argument(help="a camera set (JSON), e.g. from `vfs calibrate --world-camera`")],
    photo: Annotated[
        list[str],
        typer.Option(
            help="CAMERA=PATH: a photo by that camera of the board lying face up on the floor; repeat for more "
            "photos of it elsewhere on the floor (the first gives the origin and X)"
        ),
    ],
    board: Annotated[Path, typer.Option(help="board.json of the session (its `board`) or a board alone")],
    out: Annotated[Path, typer.Option(help="camera set to write, in the floor's frame")],
    origin: Annotated[
        str, typer.Option(help="metres X,Y,Z: where the first photo's board origin lies in the new world frame")
    ] = "0,0,0",
    as_json: Annotated[bool, typer.Option("--json", help="print the report as JSON")] = False,
) -> None:
    """Lay the world on the floor: the set's poses in the frame of a board lying face up on the
    floor, seen by any of its cameras (X along the board's x, Z along its y, Y up). The
    cameras keep their relative poses; camera areas are dropped (set them again)."""
    from app.calibrate import BoardSession, floor_from_photos, read_json_file
    from estimator.calibration.board import BoardSpec
    from estimator.calibration.intrinsics import CalibrationError
    from estimator.camera import CameraSet, CameraSetError

    try:
        xyz = tuple(float(v) for v in origin.split(","))
    except ValueError:
        xyz = ()
    if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz):
        raise _fail(f"--origin {origin!r}: give three numbers in metres, e.g. 0,0,0")
    pairs = [p.split("=", 1) for p in photo]
    if any(len(p) != 2 or not p[0] or not p[1] for p in pairs):
        raise _fail(f"--photo {photo}: give each as CAMERA=PATH, e.g. cam0=floor.jpg")
    try:
        data = json.loads(board.read_text()) if board.is_file() else None
        spec = (
            read_json_file(board, BoardSession).board
            if isinstance(data, dict) and "board" in data
            else read_json_file(board, BoardSpec)
        )
        photos = [(camera, Path(path)) for camera, path in pairs]
        cams, report = floor_from_photos(CameraSet.load(cameras), photos, spec, cast(Any, xyz))
    except (CalibrationError, CameraSetError, FileNotFoundError, json.JSONDecodeError) as exc:
        raise _fail(f"{exc} (nothing written)") from None
    cams.save(out)
    if as_json:
        typer.echo(json.dumps(report))
        return
    for r in report["photos"]:
        typer.echo(f"{r['image']}: board found by {r['camera']}, {r['corners']} corners, {r['rms_px']} px RMS")
    for name, c in report["centres_m"].items():
        typer.echo(f"{name}: centre {c} m")
    if report["areas_dropped"]:
        typer.echo(f"{report['areas_dropped']} camera areas dropped: set them again in the new frame")
    typer.echo(f"wrote {out}")


@app.command("listen")
def listen_cmd(
    url: Annotated[str, typer.Option(help="the console's pose stream")] = "ws://127.0.0.1:8000/ws/pose",
    seconds: Annotated[float | None, typer.Option(help="stop after this long (default: until Ctrl-C)")] = None,
    vmc: Annotated[
        str | None, typer.Option(help="instead: receive VMC (OSC) on UDP [HOST:]PORT, as Unity's receivers do")
    ] = None,
    livelink: Annotated[
        str | None, typer.Option(help="instead: receive Live Link JSON on UDP [HOST:]PORT, as Unreal's plugin does")
    ] = None,
) -> None:
    """Reference client of the pose outputs: /ws/pose (the skeleton, then rate and latency; token
    from VFS_TOKEN or the console's own <data_dir>/console-token), or with --vmc / --livelink a
    UDP receiver that rebuilds the joints' world positions from the bones it receives."""
    from app.pose_listener import listen, listen_livelink, listen_vmc

    if vmc and livelink:
        raise _fail("give --vmc or --livelink, not both (run two listeners)")
    if vmc or livelink:
        option, bind = ("--vmc", vmc) if vmc else ("--livelink", livelink)
        try:
            (listen_vmc if vmc else listen_livelink)(str(bind), seconds, typer.echo)
        except ValueError as exc:
            raise _fail(f"{option} {bind}: {exc}") from None
        except OSError as exc:
            raise _fail(f"{option} {bind}: cannot listen there: {exc} (is another receiver on that port?)") from None
        return
    try:
        from app.console.guard import known_token

        settings = get_settings()
        listen(url, known_token(settings.token, settings.data_dir), seconds, typer.echo)
    except (OSError, TimeoutError) as exc:
        raise _fail(f"cannot connect to {url}: {exc} (is `vfs serve` running?)") from None
    except Exception as exc:  # websockets' handshake errors (401/403) name the status
        raise _fail(f"{url}: {exc}") from None


@app.command("export")
def export_cmd(
    show: Annotated[int, typer.Option(help="the show's id (GET /api/shows, or the dashboard)")],
    fmt: Annotated[str, typer.Option("--format", help="glb (glTF 2.0), bvh or jsonl")] = "glb",
    out: Annotated[Path | None, typer.Option(help="file to write (default: show<N>.<format> here)")] = None,
    take: Annotated[int | None, typer.Option(min=0, help="bvh: which take (default: the first with motion)")] = None,
    raw: Annotated[bool, typer.Option(help="glb: also the raw estimate, an animation per take")] = False,
) -> None:
    """Export a show's stored motion from the console's database (VFS_DATA_DIR): glTF with the
    skinned body and an animation per take, BVH of one take, or the estimate records."""
    from app.console.show_spec import ShowSpec
    from app.console.store import Store
    from app.show_export import show_glb, takes_from_records, write_records_bvh

    if fmt not in ("glb", "bvh", "jsonl"):
        raise _fail(f"--format {fmt}: choose glb, bvh or jsonl")
    settings = get_settings()
    if not settings.db_path.is_file():
        raise _fail(f"no console database at {settings.db_path} (set VFS_DATA_DIR to the console's data folder)")
    store = Store(settings.db_path)
    try:
        rec = store.show(show)
        if rec is None:
            raise _fail(f"--show {show}: no such show in {settings.db_path}")
        target = out or Path(f"show{show}.{fmt}")
        records = list(store.motion(show))
        if fmt == "jsonl":
            with open(target, "w") as f:
                for r in records:
                    f.write(json.dumps(r) + "\n")
        else:
            spec = ShowSpec.model_validate(rec["config"])
            asset = store.asset("body", spec.body)
            if asset is None:
                raise _fail(f"show {show}'s body {spec.body!r} is no longer registered")
            b = _load_body(Path(asset["path"]))
            try:
                if fmt == "bvh":
                    write_records_bvh(b, records, target, take)  # checks the take before it writes
                else:
                    takes = takes_from_records(records, b.skeleton.names)
                    takes += takes_from_records(records, b.skeleton.names, "raw") if raw else []
                    if not takes:
                        raise ValueError("no estimated frames")
                    target.write_bytes(show_glb(b, takes, f"show {show}"))
            except ValueError as exc:
                raise _fail(f"show {show}: {exc}: nothing written") from None
    finally:
        store.close()
    typer.echo(f"show {show}: {len(records)} records -> {target}")


@app.command("demo")
def demo(
    cameras: Annotated[
        int,
        typer.Option(help="2: the area's pair (the show's rig); 4: with the pair facing it (the paper's experiments)"),
    ] = 2,
) -> None:
    """Prepare the demo once (default body, footage, dictionary; cached) and serve the looping show."""
    _serve(get_settings(), True, True, time.time(), cameras)


def main() -> None:
    from app.schedule import passive_openmp_threads

    passive_openmp_threads()
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    main()
