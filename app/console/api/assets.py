"""/api/bodies (list; fit to footage), /api/dictionaries (list; build from uploaded BVH files) and /api/jobs."""

from __future__ import annotations

import re
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends, File, Form, UploadFile
from pydantic import BaseModel, ConfigDict, Field

from app.console.api.deps import NAME_PATTERN, ConsoleDep, SetName, require_token
from app.console.api.models import Asset, JobStatus, refusals
from app.console.body_fit_job import start_body_fit
from app.console.console import ConsoleError
from app.console.show_spec import RecordedSourceSpec
from app.console.uploads import file_size
from estimator.body_fit import SLIDERS

router = APIRouter(tags=["assets"], dependencies=[Depends(require_token)], responses=refusals(404, 409, 413))

NAME = re.compile(r"^[A-Za-z0-9_.-]{1,80}$")


@router.get("/api/bodies", response_model=list[Asset])
def list_bodies(console: ConsoleDep) -> list[dict]:
    return console.store.assets("body")


@router.get("/api/dictionaries", response_model=list[Asset])
def list_dictionaries(console: ConsoleDep) -> list[dict]:
    return console.store.assets("dictionary")


@router.post("/api/dictionaries", response_model=JobStatus, status_code=202)
def build_dictionary(
    name: Annotated[
        str, Form(min_length=1, max_length=80, pattern=NAME_PATTERN, description="the new dictionary's name")
    ],
    body: Annotated[str, Form(min_length=1, max_length=80, description="the body the recordings are retargeted onto")],
    files: Annotated[list[UploadFile], File(description="BVH recordings")],
    console: ConsoleDep,
    threshold_deg: Annotated[float, Form(gt=0, le=180, description="d1 clustering threshold (paper: 7)")] = 7.0,
    fps: Annotated[float, Form(gt=0, le=1000, description="common rate the recordings are resampled to")] = 60.0,
) -> dict:
    """Start a background job building a dictionary; poll GET /api/jobs/{id} for progress.
    The files are parsed on a worker thread, at most VFS_UPLOAD_FILES of them and
    VFS_UPLOAD_MB in all; nothing of a refused upload stays on disk."""
    limits = console.settings.upload_limits
    if len(files) > limits.max_files:
        raise ConsoleError(413, f"{len(files)} files; at most {limits.max_files} are accepted (VFS_UPLOAD_FILES)")
    total = 0
    for i, f in enumerate(files):
        fname = f.filename or f"upload{i}.bvh"
        if not fname.lower().endswith(".bvh"):
            raise ConsoleError(422, f"{fname}: only BVH files (.bvh) can build a dictionary")
        total += file_size(f.file)
    if total > limits.max_bytes:
        raise ConsoleError(413, f"the files are larger than {limits.max_bytes // 2**20} MB in all (VFS_UPLOAD_MB)")
    tmp = Path(tempfile.mkdtemp(prefix="vfs-bvh-"))
    try:
        paths = []
        for i, f in enumerate(files):
            p = tmp / f"{i:03d}_{Path(f.filename or f'upload{i}.bvh').name}"
            with p.open("wb") as out:
                shutil.copyfileobj(f.file, out)
            paths.append(p)
        job = console.build_dictionary_job(name, body, paths, threshold_deg, fps)  # parses them before it returns
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return vars(job)


class BodyFitRequest(BaseModel):
    """A body fitted to footage of the stage: see `vfs body fit`."""

    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=80, pattern=NAME_PATTERN, description="the fitted body's name")
    body: str = Field(min_length=1, max_length=80, description="the body to start from")
    dictionary: str = Field(min_length=1, max_length=80, description="a dictionary built for that body")
    camera_set: str = Field(min_length=1, max_length=64)
    source: RecordedSourceSpec = Field(description="footage that begins with her on the stage (a walk-in)")
    profile: str = Field("best", min_length=1, max_length=80, description="estimator profile of the posture")
    seconds: float = Field(3.0, ge=0.5, le=30, description="seconds from the footage's start fitted to")
    rounds: int = Field(2, ge=1, le=5, description="posture-then-phenotype rounds")
    sliders: list[str] = Field(
        default_factory=lambda: list(SLIDERS),
        min_length=1,
        description="the sliders fitted; the others keep the body's",
    )


@router.post("/api/bodies/fit", response_model=JobStatus, status_code=202)
def fit_body(request: BodyFitRequest, console: ConsoleDep) -> dict:
    """Start a background job fitting the phenotype to the footage's first seconds, the
    posture estimated alongside; poll GET /api/jobs/{id}. Its result: the phenotype, per
    slider the range the silhouettes do not tell apart, and the similarity per camera of
    the start and the fitted body; the body is registered as `name`."""
    job = start_body_fit(
        console,
        request.name,
        request.body,
        request.dictionary,
        request.camera_set,
        request.source,
        request.profile,
        request.seconds,
        request.rounds,
        request.sliders,
    )
    return vars(job)


@router.post("/api/dictionaries/{name}/coverage")
def dictionary_coverage(
    name: SetName,
    body: Annotated[str, Form(min_length=1, max_length=80, description="the body the dictionary was built for")],
    files: Annotated[list[UploadFile], File(description="BVH recordings of the choreography to check")],
    console: ConsoleDep,
    fps: Annotated[float, Form(gt=0, le=1000, description="the rate the recordings are resampled to")] = 60.0,
) -> dict:
    """Does this dictionary cover these recordings? The report of `vfs dictionary coverage`
    (per recording the joint distances to the nearest prototype in cm and the share of frames
    beyond the threshold, the furthest frames by file and second) and its histogram as a
    base64 PNG (`histogram_png`)."""
    import base64

    from app.coverage_report import coverage_report, histogram_png
    from estimator.bvh import BvhError, read_bvh
    from estimator.retarget import retarget

    d, b = console.dictionary(name), console.body(body)
    limits = console.settings.upload_limits
    if len(files) > limits.max_files:
        raise ConsoleError(413, f"{len(files)} files; at most {limits.max_files} are accepted (VFS_UPLOAD_FILES)")
    if sum(file_size(f.file) for f in files) > limits.max_bytes:
        raise ConsoleError(413, f"the files are larger than {limits.max_bytes // 2**20} MB in all (VFS_UPLOAD_MB)")
    motions = []
    with tempfile.TemporaryDirectory(prefix="vfs-coverage-") as tmp:
        for i, f in enumerate(files):
            fname = Path(f.filename or f"upload{i}.bvh").name
            if not fname.lower().endswith(".bvh"):
                raise ConsoleError(422, f"{fname}: only BVH files (.bvh) can be checked", field="files")
            path = Path(tmp) / fname
            with path.open("wb") as out:
                shutil.copyfileobj(f.file, out)
            try:
                m = retarget(read_bvh(path), b.skeleton).resample(fps)
            except (BvhError, ValueError) as exc:
                raise ConsoleError(422, f"{fname}: {exc}", field="files") from None
            motions.append(replace(m, source=fname))
    try:
        report, cov = coverage_report(d, b, motions)
    except ValueError as exc:
        raise ConsoleError(422, str(exc), field="body") from None
    png = histogram_png(cov.joint_cm, f"{name}: {len(cov.joint_cm)} frames")
    return report | {"histogram_png": base64.b64encode(png).decode()}


@router.get("/api/jobs/{job_id}", response_model=JobStatus)
def job_status(job_id: str, console: ConsoleDep) -> dict:
    job = console.jobs.get(job_id)
    if job is None:
        raise ConsoleError(404, f"no job {job_id!r}")
    return vars(job)
