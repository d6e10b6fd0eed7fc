"""/api/cameras (the running show's cameras) and /api/camera-sets (calibration and areas)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Depends, File, Form, Response, UploadFile
from pydantic import BaseModel, ConfigDict, Field

from app.console.api.deps import ConsoleDep, SetName, require_token
from app.console.api.models import CameraStatus, refusals
from app.console.console import Console, ConsoleError
from app.console.show import ShowRunner
from app.console.uploads import file_size
from estimator.camera import AreaModel, CameraSetModel, StageMetres

#: A camera file is a few kilobytes a camera.
MAX_CAMERA_FILE_BYTES = 16 << 20
router = APIRouter(tags=["cameras"], dependencies=[Depends(require_token)], responses=refusals(404, 409))


def _runner(console: Console) -> ShowRunner:
    runner = console.runner
    if runner is None:
        raise ConsoleError(409, "no show has run since the server started: start one to see its cameras")
    return runner


@router.get("/api/cameras", response_model=list[CameraStatus])
def list_cameras(console: ConsoleDep) -> list[dict]:
    """State, fps and dropped frames of the current (or last) show's cameras."""
    return _runner(console).status()["cameras"]


@router.get("/api/cameras/{name}", response_model=CameraStatus)
def camera_state(name: str, console: ConsoleDep) -> dict:
    for cam in _runner(console).status()["cameras"]:
        if cam["name"] == name:
            return cam
    raise ConsoleError(404, f"the show has no camera {name!r}")


@router.get("/api/cameras/{name}/frame.jpg", responses={200: {"content": {"image/jpeg": {}}}})
def camera_frame(name: str, console: ConsoleDep) -> Response:
    """The newest image with the estimated silhouette contour (white), the smoothed
    posture's (yellow) and the tracked target (red cross)."""
    runner = _runner(console)
    if name not in runner.cameras.names:
        raise ConsoleError(404, f"the show has no camera {name!r}; cameras: {list(runner.cameras.names)}")
    jpeg = runner.overlay_jpeg(name)
    if jpeg is None:
        raise ConsoleError(409, f"camera {name!r} has delivered no frame yet")
    return Response(jpeg, media_type="image/jpeg", headers={"Cache-Control": "no-store"})


@router.get("/api/camera-sets", response_model=list[str])
def list_camera_sets(console: ConsoleDep) -> list[str]:
    return console.store.camera_sets()


@router.get("/api/camera-sets/{name}")
def get_camera_set(name: SetName, console: ConsoleDep) -> dict[str, Any]:
    """The camera set in the JSON schema of docs/formats.md (cameras and areas)."""
    return console.camera_set(name).to_dict()


@router.put("/api/camera-sets/{name}")
def put_camera_set(
    name: SetName,
    data: Annotated[CameraSetModel, Body(description="camera set JSON (docs/formats.md)")],
    console: ConsoleDep,
) -> dict[str, Any]:
    """Replace or create a camera set; 422 with the reason when it is not valid (the schema,
    or areas that name unknown cameras)."""
    return console.put_camera_set(name, data.model_dump(mode="json")).to_dict()


@router.post("/api/camera-sets/{name}/import", status_code=201, responses=refusals(404, 409, 413))
def import_camera_set(
    name: SetName,
    file: Annotated[
        UploadFile,
        File(description="OpenCV FileStorage (.yml, .yaml, .xml), aniposelib/Pose2Sim .toml or Qualisys .qca(.txt)"),
    ],
    console: ConsoleDep,
    unit: Annotated[Literal["m", "mm"], Form(description="the file's length unit (a .qca is always mm)")] = "m",
    convention: Annotated[
        Literal["world-to-camera", "camera-to-world"],
        Form(description="how the file gives the poses (a .qca fixes its own)"),
    ] = "world-to-camera",
    fps: Annotated[float, Form(ge=1, le=1000, description="the cameras' frame rate")] = 100.0,
) -> dict[str, Any]:
    """A rig calibrated by another tool, saved as the camera set `name` (docs/calibration.md);
    422 naming what is wrong (a unit or convention the numbers contradict, a matrix, a key)."""
    from app.camera_files import CameraFileError, format_of, import_cameras

    try:
        fmt = format_of(Path(file.filename or "upload"))
    except CameraFileError:
        raise ConsoleError(
            422, f"{file.filename!r}: give a .yml, .yaml, .xml (OpenCV), .toml (aniposelib) or .qca/.qca.txt (QTM) file"
        ) from None
    suffix = ".qca" if fmt == "qca" else Path(file.filename or "").suffix.lower()
    limits = console.settings.upload_limits
    if file_size(file.file) > min(limits.max_bytes, MAX_CAMERA_FILE_BYTES):
        raise ConsoleError(413, f"{file.filename}: a camera file is not that large (at most 16 MB)")
    with tempfile.TemporaryDirectory(prefix="vfs-cameras-") as tmp:  # FileStorage reads from a path
        path = Path(tmp) / f"upload{suffix}"
        with path.open("wb") as out:
            shutil.copyfileobj(file.file, out)
        try:
            cams = import_cameras(path, fmt, unit, convention, fps)
        except CameraFileError as exc:
            raise ConsoleError(422, str(exc).replace(str(path), str(file.filename))) from None
    return console.put_camera_set(name, cams.to_dict()).to_dict()


@router.get(
    "/api/camera-sets/{name}/export.{fmt}",
    responses={200: {"content": {"application/x-yaml": {}, "application/toml": {}}}},
)
def export_camera_set(name: SetName, fmt: Literal["yml", "toml"], console: ConsoleDep) -> Response:
    """The camera set as OpenCV FileStorage YAML (`export.yml`) or aniposelib TOML (`export.toml`)."""
    from app.camera_files import CameraFileError, export_cameras

    cams = console.camera_set(name)
    with tempfile.TemporaryDirectory(prefix="vfs-cameras-") as tmp:
        path = Path(tmp) / f"{name}.{fmt}"
        try:
            export_cameras(cams, path)
        except CameraFileError as exc:
            raise ConsoleError(422, str(exc)) from None
        data = path.read_bytes()
    media = "application/toml" if fmt == "toml" else "application/x-yaml"
    headers = {"Content-Disposition": f'attachment; filename="{name}.{fmt}"'}
    return Response(data, media_type=media, headers=headers)


@router.get("/api/camera-sets/{name}/areas")
def get_areas(name: SetName, console: ConsoleDep) -> list[dict[str, Any]]:
    """The camera areas: which camera pair tracks the performer where on the floor."""
    return console.camera_set(name).to_dict()["areas"]


class AreasBody(BaseModel):
    """The body of both `PUT .../areas` and `POST .../areas/check`: the areas, and optionally
    the stage they must cover together."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    areas: list[AreaModel] = Field(max_length=64, description="areas as in docs/formats.md")
    stage_x: tuple[StageMetres, StageMetres] | None = Field(None, description="metres: the stage the areas must cover")
    stage_z: tuple[StageMetres, StageMetres] | None = None

    def proposal(self, console: Console, name: str) -> tuple[dict[str, Any], list[str]]:
        """The camera set with these areas, and their problems (nothing saved)."""
        data = console.camera_set(name).to_dict() | {"areas": [a.model_dump(mode="json") for a in self.areas]}
        stage = (self.stage_x, self.stage_z) if self.stage_x and self.stage_z else None
        return data, console.area_problems(name, data, stage)


@router.put("/api/camera-sets/{name}/areas")
def put_areas(name: SetName, body: AreasBody, console: ConsoleDep) -> list[dict[str, Any]]:
    """Replace the areas of a camera set; 422 with the reasons (unknown camera, fewer than two
    cameras, empty ranges, a camera not seeing its area, gaps between areas, with `stage_x`
    and `stage_z` the stage not covered) and nothing saved when they are not valid."""
    data, problems = body.proposal(console, name)
    if problems:
        raise ConsoleError(422, "; ".join(problems))
    return console.put_camera_set(name, data).to_dict()["areas"]


@router.post("/api/camera-sets/{name}/areas/check")
def check_areas(name: SetName, body: AreasBody, console: ConsoleDep) -> dict[str, Any]:
    """Problems of proposed areas (nothing saved), and per area how much each camera misses;
    the same body as PUT .../areas."""
    return {"problems": body.proposal(console, name)[1]}


@router.post("/api/cameras/{name}/recover")
def recover_camera(name: str, console: ConsoleDep) -> dict[str, Any]:
    """Re-estimate a bumped camera's orientation from its static background (the turn that
    maps the empty-stage features onto where they are now) and save it into the show's camera
    set. The running show keeps the old pose: start a new show to use the recovered one."""
    return console.recover_camera(name)
