"""/api/cameras (the running show's cameras) and /api/camera-sets (calibration and areas)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, Response
from pydantic import BaseModel, ConfigDict, Field

from app.console.api.deps import ConsoleDep, SetName, require_token
from app.console.api.models import CameraStatus, refusals
from app.console.console import Console, ConsoleError
from app.console.show import ShowRunner
from estimator.camera import AreaModel, CameraSetModel, StageMetres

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


@router.get("/api/camera-sets/{name}/areas")
def get_areas(name: SetName, console: ConsoleDep) -> list[dict[str, Any]]:
    """The camera areas: which camera pair tracks the performer where on the floor."""
    return console.camera_set(name).to_dict()["areas"]


@router.put("/api/camera-sets/{name}/areas")
def put_areas(
    name: SetName,
    areas: Annotated[list[AreaModel], Body(description="areas as in docs/formats.md", max_length=64)],
    console: ConsoleDep,
) -> list[dict[str, Any]]:
    """Replace the areas of a camera set; 422 with the reasons (unknown camera, fewer than two
    cameras, empty ranges, a camera not seeing its area, gaps between areas) and nothing saved
    when they are not valid."""
    data = console.camera_set(name).to_dict() | {"areas": [a.model_dump(mode="json") for a in areas]}
    problems = console.area_problems(name, data, None)
    if problems:
        raise ConsoleError(422, "; ".join(problems))
    return console.put_camera_set(name, data).to_dict()["areas"]


class AreaCheck(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    areas: list[dict[str, Any]] = Field(max_length=64)
    stage_x: tuple[StageMetres, StageMetres] | None = Field(None, description="metres: the stage the areas must cover")
    stage_z: tuple[StageMetres, StageMetres] | None = None


@router.post("/api/camera-sets/{name}/areas/check")
def check_areas(name: SetName, body: AreaCheck, console: ConsoleDep) -> dict[str, Any]:
    """Problems of proposed areas (nothing saved), and per area how much each camera misses."""
    data = console.camera_set(name).to_dict() | {"areas": body.areas}
    stage = (body.stage_x, body.stage_z) if body.stage_x and body.stage_z else None
    return {"problems": console.area_problems(name, data, stage)}


@router.post("/api/cameras/{name}/recover")
def recover_camera(name: str, console: ConsoleDep) -> dict[str, Any]:
    """Re-estimate a bumped camera's orientation from its static background (the turn that
    maps the empty-stage features onto where they are now) and save it into the show's camera
    set. The running show keeps the old pose: start a new show to use the recovered one."""
    return console.recover_camera(name)
