"""Your own stage, step by step (the /setup page): sources tried now, footage uploaded, the
empty stage captured or shown, and a body from phenotype sliders with a preview
(app/console/stage_setup.py)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, File, Form, Query, Response, UploadFile
from pydantic import BaseModel, ConfigDict, Field

from app.console.api.deps import NAME_PATTERN, ConsoleDep, require_token
from app.console.api.models import Asset, refusals
from app.console.show_spec import LiveSourceSpec, RecordedSourceSpec
from app.console.stage_setup import body_preview_png, phenotype_body, register_body, save_footage, stage_backgrounds
from app.console.uploads import file_size
from estimator.body import Phenotype
from estimator.synth.scenario import BodyConfig

router = APIRouter(tags=["stage"], dependencies=[Depends(require_token)], responses=refusals(404, 409, 413))

Share = Annotated[float, Query(ge=0, le=1, allow_inf_nan=False)]


class SourceCheck(BaseModel):
    """A show's source and the camera set it is for, to try before the show is made."""

    model_config = ConfigDict(extra="forbid")
    camera_set: str = Field(min_length=1, max_length=64, description="the camera set the source is for")
    source: RecordedSourceSpec | LiveSourceSpec = Field(discriminator="kind")


class NewBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=80, pattern=NAME_PATTERN)
    phenotype: BodyConfig = Field(description="the sliders, each 0 to 1 (0.5 average; gender 0 female .. 1 male)")


@router.post("/api/sources/check")
def check_sources(body: SourceCheck, console: ConsoleDep) -> dict[str, Any]:
    """Open each camera's source (a live device or URL, or footage) and read one frame, now:
    per camera `ok`, `size`, the `error` in words and a small JPEG `snapshot` (base64). A
    show is created only from sources that pass (POST /api/shows checks them too)."""
    return {"cameras": console.probe_sources(body.source, body.camera_set)}


@router.post("/api/sources/background")
def capture_background(body: SourceCheck, console: ConsoleDep) -> dict[str, Any]:
    """The empty stage: live cameras capture it now (clear the stage first) and the source
    returned carries the clips; recorded footage shows the one it brings. Per camera a
    snapshot (base64 JPEG) of it."""
    return stage_backgrounds(console, body.camera_set, body.source)


@router.post("/api/footage", status_code=201)
def upload_footage(
    name: Annotated[
        str,
        Form(
            min_length=1, max_length=80, pattern=NAME_PATTERN, description="its folder name under <data_dir>/footage/"
        ),
    ],
    camera_set: Annotated[str, Form(min_length=1, max_length=64, description="the camera set it was filmed with")],
    files: Annotated[
        list[UploadFile],
        File(description="one video per camera, named <camera>.mkv; optionally background_<camera>.mkv"),
    ],
    console: ConsoleDep,
) -> dict[str, Any]:
    """Footage saved into the data folder and every camera tried: the recorded source to
    make a show of, and per camera its check and snapshot. 422 naming the file or camera
    (a name that is no camera of the set, a camera without video, a file that is no video,
    another image size), and nothing kept."""
    given = [(f.filename or "upload", f.file, file_size(f.file)) for f in files]
    return save_footage(console, name, camera_set, given)


@router.get("/api/bodies/preview", responses={200: {"content": {"image/png": {}}}, **refusals(503)})
def body_preview(
    console: ConsoleDep,
    gender: Share = 0.0,
    age: Share = 0.5,
    muscle: Share = 0.5,
    weight: Share = 0.5,
    height: Share = 0.5,
    proportions: Share = 0.5,
) -> Response:
    """The body of these sliders at rest, front and side, with its height (PNG). The body is
    built once per phenotype (seconds) and kept, so that choosing it costs nothing more."""
    body, _ = phenotype_body(console, Phenotype(gender, age, muscle, weight, height, proportions))
    return Response(body_preview_png(body), media_type="image/png")


@router.post("/api/bodies", response_model=Asset, status_code=201, responses=refusals(503))
def create_body(new: NewBody, console: ConsoleDep) -> dict[str, Any]:
    """The body of a phenotype registered under a name, for shows and dictionaries."""
    return register_body(console, new.name, new.phenotype.phenotype(), new.phenotype.match_faces)
