"""`vfs synth-board` and `vfs calibrate`: board footage with ground truth, and a camera set
from a folder of board images per camera.

Image folder layout (what `vfs synth-board` writes, and what a crew records):
  <dir>/board.json           the board (BoardSpec) and which views lie on the floor
  <dir>/<camera>/<view>.png  one image per camera and moment; the same file name in two
                             camera folders means the same moment (shared view)
  <dir>/<camera>.mp4         or a synchronised video per camera instead: every
                             `video_step`-th frame becomes a view
"""

from __future__ import annotations

import json
import logging
import re
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TypeVar

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from app.video import VIDEO_SUFFIXES
from estimator.calibration.board import BoardDetection, BoardDetector, BoardSpec
from estimator.calibration.extrinsics import Extrinsics, calibrate_extrinsics
from estimator.calibration.intrinsics import CalibrationError, Intrinsics, calibrate_intrinsics, fixed_intrinsics
from estimator.camera import Camera, CameraSet
from estimator.numbers import Finite, Integer

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class BoardSession(BaseModel):
    """board.json: the board, and the floor views (file stems) of the session."""

    model_config = ConfigDict(extra="forbid")
    board: BoardSpec
    floor_view: str | None = Field(None, description="view with the board face up on the floor at the origin")
    floor_origin: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="metres, world, of that view")
    more_floor_views: list[str] = Field(default_factory=list, description="the board on the floor elsewhere")
    fps: float = Field(100.0, gt=0, description="the cameras' frame rate, written into the camera set")
    video_step: int = Field(10, ge=1, description="from a video per camera, take every n-th frame as a view")


def synth_board_footage(
    out: Path, pairs: tuple[int, ...], views: int, floors: int, seed: int, progress: Callable[[int, int], None]
) -> dict[str, Any]:
    """Render a calibration session of the default rig (with lens distortion) into `out`."""
    from estimator.synth.board import BoardRenderer, board_poses
    from estimator.synth.stage import StageSpec, build_rig

    board = BoardSpec(squares_x=8, squares_y=6, square_m=0.2, marker_m=0.15, dictionary="DICT_4X4_50")
    rig = build_rig(StageSpec(pairs=pairs))
    rig = CameraSet(tuple(replace(c, dist=np.array([-0.12, 0.05, 0.0, 0.0, 0.0])) for c in rig.cameras), rig.areas)
    poses = board_poses(board, rig, views, seed, floors)
    renderer = BoardRenderer(board, seed + 1)
    out.mkdir(parents=True, exist_ok=True)
    total = len(poses) * len(rig.cameras)
    for i, cam in enumerate(rig.cameras):
        (out / cam.name).mkdir(exist_ok=True)
        for v, pose in enumerate(poses):
            cv2.imwrite(str(out / cam.name / f"view{v:03d}.png"), renderer.render(cam, pose))
            progress(i * len(poses) + v + 1, total)
    floor_names = [f"view{v:03d}" for v, p in enumerate(poses) if p.floor]
    session = BoardSession(
        board=board,
        floor_view=floor_names[0],
        floor_origin=(float(poses[views].t[0]), float(poses[views].t[1]), float(poses[views].t[2])),
        more_floor_views=floor_names[1:],
        fps=rig.cameras[0].fps,
    )
    (out / "board.json").write_text(session.model_dump_json(indent=2) + "\n")
    rig.save(out / "cameras_truth.json")
    return {"cameras": len(rig.cameras), "views": len(poses), "out": str(out)}


@dataclass(frozen=True)
class CalibrationReport:
    cameras: CameraSet
    intrinsics: dict[str, Intrinsics]
    extrinsics: Extrinsics
    view_names: list[str]
    views: SessionViews
    fixed_lenses: frozenset[str] = frozenset()

    def summary(self) -> dict[str, Any]:
        cams = {}
        for name, intr in self.intrinsics.items():
            pose = self.extrinsics.poses[name]
            K = self.extrinsics.intrinsics[name].K
            cams[name] = camera_summary(intr, self.views.detections[name], self.view_names) | {
                "lens": "given (--intrinsics)" if name in self.fixed_lenses else "calibrated",
                "fx_fy_px": [round(float(K[0, 0]), 2), round(float(K[1, 1]), 2)],
                "principal_point_px": [round(float(K[0, 2]), 2), round(float(K[1, 2]), 2)],
                "pose_rms_px": round(pose.rms_px, 3),
                "centre_m": np.round(pose.center_world, 4).tolist(),
            }
        return {
            "views": self.view_names,
            "cameras": cams,
            "shared_views": {f"{a}-{b}": n for (a, b), n in sorted(self.extrinsics.shared_views.items())},
            "rms_px": round(self.extrinsics.rms_px, 3),
        }


def load_session(folder: Path) -> tuple[BoardSession, dict[str, dict[str, Path]]]:
    """board.json and the image files per camera; CalibrationError names what is missing."""
    if not folder.is_dir():
        raise CalibrationError(f"{folder} is not a folder of board images")
    try:
        session = BoardSession.model_validate_json((folder / "board.json").read_text())
    except FileNotFoundError:
        raise CalibrationError(f"{folder}/board.json is missing: it names the board (see `vfs synth-board`)") from None
    except ValidationError as exc:
        raise CalibrationError(f"{folder}/board.json: {exc.errors()[0]['loc']}: {exc.errors()[0]['msg']}") from None
    for video in sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES):
        _extract_views(video, folder / video.stem, session.video_step)
    files = {
        d.name: {p.stem: p for p in sorted(d.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
        for d in sorted(folder.iterdir())
        if d.is_dir()
    }
    files = {c: f for c, f in files.items() if f}
    if not files:
        raise CalibrationError(
            f"{folder} has no camera folders with images ({', '.join(IMAGE_SUFFIXES)}) and no video per camera "
            f"(<camera>{'|'.join(VIDEO_SUFFIXES)})"
        )
    return session, files


def _extract_views(video: Path, out: Path, step: int) -> None:
    """Every `step`-th frame of a camera's video as out/frameNNNNNN.png (once): synchronised
    cameras' videos give the same names for the same moments."""
    if out.is_dir() and any(out.iterdir()):
        return
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise CalibrationError(f"{video} cannot be opened as a video; replace it or give images")
    out.mkdir(parents=True, exist_ok=True)
    i = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        if i % step == 0:
            grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            cv2.imwrite(str(out / f"frame{i:06d}.png"), grey)
        i += 1
    cap.release()
    if i == 0:
        raise CalibrationError(f"{video} holds no frames")


@dataclass(frozen=True)
class SessionViews:
    """A session's board detections: per camera, view index -> what was found, and the
    cameras' image sizes; `view_names` maps view indices to file stems."""

    session: BoardSession
    view_names: list[str]
    detections: dict[str, dict[int, BoardDetection]]
    sizes: dict[str, tuple[int, int]]


def detect_folder(
    folder: Path,
    progress: Callable[[int, int], None] | None = None,
    on_detection: Callable[[str, str, BoardDetection], None] | None = None,
) -> SessionViews:
    """The board in every image of the session; CalibrationError names a file that is not an
    image, or an image of another size than the camera's others."""
    session, files = load_session(folder)
    names = sorted({stem for f in files.values() for stem in f})
    index = {n: i for i, n in enumerate(names)}
    detector = BoardDetector(session.board)
    dets: dict[str, dict[int, BoardDetection]] = {}
    sizes: dict[str, tuple[int, int]] = {}
    total, done = sum(len(f) for f in files.values()), 0
    for cam, imgs in files.items():
        dets[cam] = {}
        for stem, path in imgs.items():
            img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise CalibrationError(f"{path} cannot be read as an image; replace or remove it")
            size = (img.shape[1], img.shape[0])
            if sizes.setdefault(cam, size) != size:
                raise CalibrationError(f"{path} is {size[0]}x{size[1]}, other images of {cam} are {sizes[cam]}")
            dets[cam][index[stem]] = detector.detect(img)
            if on_detection is not None:
                on_detection(cam, stem, dets[cam][index[stem]])
            done += 1
            if progress is not None:
                progress(done, total)
    return SessionViews(session, names, dets, sizes)


def camera_summary(intr: Intrinsics, dets: dict[int, BoardDetection], view_names: list[str]) -> dict[str, Any]:
    """One camera's part of a report: views used and rejected (with reasons), which detector
    found each view, the intrinsics' fit and coverage."""
    reasons = Counter(
        re.sub(r"\b\d+(\.\d+)?\b", "#", r.split(":")[0].split("(")[0].strip()) for r in intr.rejected.values()
    )
    return {
        "views_used": len(intr.view_rms_px),
        "rejected": {view_names[v]: r for v, r in sorted(intr.rejected.items())},
        "rejected_by_reason": dict(reasons),
        "detected_by": {view_names[v]: d.method for v, d in sorted(dets.items()) if d.ok},
        "intrinsics_rms_px": round(intr.rms_px, 3),
        "coverage": np.round(intr.coverage, 2).tolist(),
        "fx_fy_px": [round(float(intr.K[0, 0]), 2), round(float(intr.K[1, 1]), 2)],
        "principal_point_px": [round(float(intr.K[0, 2]), 2), round(float(intr.K[1, 2]), 2)],
    }


def camera_intrinsics(
    views: SessionViews, cam: str, skip: set[int], fixed: dict[str, Intrinsics] | None = None
) -> Intrinsics:
    """One camera's intrinsics from its views (but `skip`), or its `fixed` ones checked against
    them; CalibrationError says how many views had the board."""
    dets = {v: d for v, d in views.detections[cam].items() if v not in skip}
    if fixed is not None and cam in fixed:
        given = fixed[cam]
        if given.size_wh != views.sizes[cam]:
            raise CalibrationError(
                f"camera {cam}: its intrinsics are for {given.size_wh[0]}x{given.size_wh[1]} images, this session's "
                f"are {views.sizes[cam][0]}x{views.sizes[cam][1]}"
            )
        return fixed_intrinsics(views.session.board, given.K, given.dist, dets, views.sizes[cam])
    try:
        return calibrate_intrinsics(views.session.board, dets, views.sizes[cam])
    except CalibrationError as exc:
        found = sum(d.ok for d in views.detections[cam].values())
        raise CalibrationError(
            f"camera {cam}: the board ({views.session.board.describe()}) was found in {found} of "
            f"{len(views.detections[cam])} images. {exc}"
        ) from None


@dataclass(frozen=True)
class IntrinsicsReport:
    """Intrinsics alone (`vfs calibrate --intrinsics-only`): a lens per camera, no poses."""

    intrinsics: dict[str, Intrinsics]
    views: SessionViews

    def summary(self) -> dict[str, Any]:
        cams = {
            c: camera_summary(i, self.views.detections[c], self.views.view_names) for c, i in self.intrinsics.items()
        }
        return {"views": self.views.view_names, "cameras": cams, "intrinsics_only": True}


def calibrate_intrinsics_folder(
    folder: Path,
    progress: Callable[[int, int], None] | None = None,
    on_detection: Callable[[str, str, BoardDetection], None] | None = None,
) -> IntrinsicsReport:
    """Each camera's lens from its own board views: the cameras need not share views, nor the
    session a floor view (a lens calibrated in the workshop, the cameras placed later)."""
    views = detect_folder(folder, progress, on_detection)
    return IntrinsicsReport({cam: camera_intrinsics(views, cam, set()) for cam in sorted(views.detections)}, views)


#: The intrinsics file's `kind` (docs/formats.md).
INTRINSICS_KIND = "vfs-intrinsics"


class LensModel(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    image_size: tuple[Integer, Integer]
    K: tuple[tuple[Finite, Finite, Finite], tuple[Finite, Finite, Finite], tuple[Finite, Finite, Finite]]
    dist: list[Finite] = Field(min_length=4, max_length=14)
    rms_px: Finite | None = None


class IntrinsicsFile(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    kind: str
    version: Integer = 1
    cameras: dict[str, LensModel]


def save_intrinsics(report: IntrinsicsReport, out: Path) -> None:
    """The intrinsics file (docs/formats.md) and, beside it, the report as JSON."""
    data = {
        "kind": INTRINSICS_KIND,
        "version": 1,
        "cameras": {
            c: {
                "image_size": list(i.size_wh),
                "K": i.K.tolist(),
                "dist": i.dist.ravel().tolist(),
                "rms_px": round(i.rms_px, 4),
            }
            for c, i in report.intrinsics.items()
        },
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=2) + "\n")
    out.with_suffix(".report.json").write_text(json.dumps(report.summary(), indent=2) + "\n")


Model = TypeVar("Model", bound=BaseModel)


def read_json_file(path: Path, model: type[Model]) -> Model:
    """A JSON file read as `model`; CalibrationError names the file and its first bad field."""
    try:
        return model.model_validate_json(path.read_text())
    except FileNotFoundError:
        raise CalibrationError(f"{path} does not exist") from None
    except ValidationError as exc:
        err = exc.errors()[0]
        raise CalibrationError(f"{path}: {'.'.join(str(p) for p in err['loc'])}: {err['msg']}") from None


def load_intrinsics(path: Path) -> dict[str, Intrinsics]:
    """Camera name -> intrinsics from an intrinsics file; CalibrationError names the file and
    what is wrong (not such a file, a matrix that is no camera matrix, a negative focal length)."""
    f = read_json_file(path, IntrinsicsFile)
    if f.kind != INTRINSICS_KIND:
        raise CalibrationError(
            f"{path}: kind {f.kind!r}, expected {INTRINSICS_KIND!r} (write it with --intrinsics-only)"
        )
    out = {}
    for name, lens in f.cameras.items():
        K = np.array(lens.K, dtype=np.float64)
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError(
                f"{path}: camera {name}: the focal lengths must be positive, got {K[0, 0]}, {K[1, 1]}"
            )
        if abs(K[2, 2] - 1) > 1e-9 or np.any(K[2, :2]) or K[1, 0] != 0:
            raise CalibrationError(
                f"{path}: camera {name}: K is not a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]"
            )
        if min(lens.image_size) <= 0:
            raise CalibrationError(f"{path}: camera {name}: image_size must be positive, got {list(lens.image_size)}")
        out[name] = Intrinsics(
            size_wh=(int(lens.image_size[0]), int(lens.image_size[1])),
            K=K,
            dist=np.array(lens.dist, dtype=np.float64),
            rms_px=float("nan") if lens.rms_px is None else float(lens.rms_px),
            view_rms_px={},
        )
    return out


def calibrate_folder(
    folder: Path,
    progress: Callable[[int, int], None] | None = None,
    on_detection: Callable[[str, str, BoardDetection], None] | None = None,
    fixed: dict[str, Intrinsics] | None = None,
    world_camera: str | None = None,
) -> CalibrationReport:
    """Detect, calibrate intrinsics per camera (or keep the `fixed` ones of cameras calibrated
    before), then the extrinsics of them all: in the frame of the board on the floor, or with
    `world_camera` in that camera's own frame (its floor views are then not used as such)."""
    views = detect_folder(folder, progress, on_detection)
    session, names = views.session, views.view_names
    index = {n: i for i, n in enumerate(names)}
    if world_camera is not None:
        session = session.model_copy(update={"floor_view": None, "more_floor_views": []})
    elif session.floor_view is None:
        raise CalibrationError(
            "board.json names no floor_view: the world frame needs the board laid on the floor, or put it on one "
            "camera (--world-camera NAME) and set the floor later; for the lenses alone, calibrate with "
            "--intrinsics-only"
        )
    floor_stems = [*([session.floor_view] if session.floor_view else []), *session.more_floor_views]
    unknown = [s for s in floor_stems if s not in index]
    if unknown:
        raise CalibrationError(f"board.json names floor views {unknown} that no camera folder has")
    floors = {index[s] for s in floor_stems}
    unused = sorted(set(fixed or {}) - set(views.detections))
    if unused:
        raise CalibrationError(f"the intrinsics name cameras {unused} that this session has no images of")
    intr = {cam: camera_intrinsics(views, cam, floors, fixed) for cam in sorted(views.detections)}
    ext = calibrate_extrinsics(
        session.board,
        intr,
        views.detections,
        None if session.floor_view is None else index[session.floor_view],
        session.floor_origin,
        [index[s] for s in session.more_floor_views],
        fixed_lenses=frozenset(fixed or {}),
        world_camera=world_camera,
    )
    cams = []
    for cam in sorted(views.detections):
        lens, pose = ext.intrinsics[cam], ext.poses[cam]
        cams.append(Camera(cam, views.sizes[cam], session.fps, lens.K, lens.dist, pose.R, pose.t))
    return CalibrationReport(CameraSet(tuple(cams), ()), intr, ext, names, views, frozenset(fixed or {}))


def board_in_photo(cams: CameraSet, camera: str, image: Path, board: BoardSpec) -> tuple[np.ndarray, dict[str, Any]]:
    """(4, 4) T_cam_board of the board in `image`, taken by `camera` of the set, and what was
    found (corners, RMS px). CalibrationError names the photo and what is wrong."""
    from estimator.calibration.extrinsics import board_pose

    if camera not in cams.names:
        raise CalibrationError(f"{image}: camera {camera!r} is none of the set's cameras {list(cams.names)}")
    cam = cams.camera(camera)
    img = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise CalibrationError(f"{image} cannot be read as an image")
    if (img.shape[1], img.shape[0]) != cam.size_wh:
        raise CalibrationError(
            f"{image} is {img.shape[1]}x{img.shape[0]}, camera {camera} takes {cam.size_wh[0]}x{cam.size_wh[1]}: "
            "give a photo from that camera"
        )
    det = BoardDetector(board).detect(img)
    if not det.ok:
        raise CalibrationError(f"{image}: the board was not found: {det.reason}")
    lens = Intrinsics(size_wh=cam.size_wh, K=cam.K, dist=cam.dist, rms_px=float("nan"), view_rms_px={})
    T_cam_board = board_pose(board, det, lens)
    if T_cam_board is None:
        raise CalibrationError(f"{image}: the board's pose cannot be solved from its {len(det.ids)} corners")
    rvec = cv2.Rodrigues(T_cam_board[:3, :3])[0]
    proj, _ = cv2.projectPoints(board.object_points()[det.ids], rvec, T_cam_board[:3, 3], cam.K, cam.dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - det.corners) ** 2, axis=1))))
    return T_cam_board, {"camera": camera, "image": str(image), "corners": len(det.ids), "rms_px": round(rms, 3)}


def floor_from_photos(
    cams: CameraSet, photos: list[tuple[str, Path]], board: BoardSpec, origin: tuple[float, float, float]
) -> tuple[CameraSet, dict[str, Any]]:
    """`cams` re-framed onto the floor on which the board lies face up in each photo (camera,
    image), the first photo's board origin at `origin` (estimator/calibration/floor.py); and
    a report (per photo the corners found and their RMS, every camera's new centre)."""
    from estimator.calibration.floor import set_floor

    found = [board_in_photo(cams, camera, image, board) for camera, image in photos]
    new = set_floor(cams, [(camera, T) for (camera, _), (T, _) in zip(photos, found, strict=True)], origin)
    report = {
        "photos": [r for _, r in found],
        "centres_m": {c.name: np.round(c.center_world, 4).tolist() for c in new.cameras},
        "areas_dropped": len(cams.areas),
    }
    return new, report


def write_report(report: CalibrationReport, out: Path) -> None:
    """The camera set (docs/formats.md) and, beside it, the report as JSON."""
    report.cameras.save(out)
    out.with_suffix(".report.json").write_text(json.dumps(report.summary(), indent=2) + "\n")


def compare_to_truth(cameras: CameraSet, truth: CameraSet) -> dict[str, dict[str, float]]:
    """Per camera: focal error (%), centre error (m) and rotation error (degrees) against a
    known camera set (e.g. `cameras_truth.json` of `vfs synth-board`)."""
    out = {}
    for cam in cameras.cameras:
        if cam.name not in truth.names:
            continue
        ref = truth.camera(cam.name)
        rot = np.degrees(np.linalg.norm(cv2.Rodrigues(cam.R @ ref.R.T)[0]))
        out[cam.name] = {
            "focal_err_pct": float((cam.K[0, 0] / ref.K[0, 0] - 1) * 100),
            "centre_err_m": float(np.linalg.norm(cam.center_world - ref.center_world)),
            "rotation_err_deg": float(rot),
        }
    return out


class ScenePointsFile(BaseModel):
    """points.json: stage points the crew measured (metres, world) and their pixels per camera."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    points: dict[str, tuple[Finite, Finite, Finite]] = Field(min_length=4)
    pixels: dict[str, dict[str, tuple[Finite, Finite]]] = Field(min_length=1)


def cameras_from_scene_points(
    lenses: dict[str, Intrinsics], points_path: Path, fps: float = 100.0
) -> tuple[CameraSet, dict[str, Any]]:
    """Every camera's pose from the scene points (estimator/calibration/scene.py) and its lens
    calibrated before; the camera set and a report (per camera: points used, points left out,
    RMS px, centre). CalibrationError names the file, the camera and what is wrong."""
    from estimator.calibration.scene import pose_from_scene_points

    f = read_json_file(points_path, ScenePointsFile)
    missing = sorted(set(f.pixels) - set(lenses))
    if missing:
        raise CalibrationError(f"{points_path}: cameras {missing} have pixels but no lens in the intrinsics")
    world = {n: np.array(p) for n, p in f.points.items()}
    cams, report = [], {}
    for name in sorted(f.pixels):
        lens = lenses[name]
        pixels = {n: np.array(p) for n, p in f.pixels[name].items()}
        try:
            found = pose_from_scene_points(lens.K, lens.dist, world, pixels, name)
        except CalibrationError as exc:
            raise CalibrationError(f"{points_path}: {exc}") from None
        cams.append(Camera(name, lens.size_wh, fps, lens.K, lens.dist, found.pose.R, found.pose.t))
        report[name] = {
            "points_used": found.pose.views,
            "left_out": list(found.outliers),
            "rms_px": round(found.pose.rms_px, 3),
            "centre_m": np.round(found.pose.center_world, 4).tolist(),
        }
    return CameraSet(tuple(cams), ()), {"cameras": report}
